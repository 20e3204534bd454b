"""Filter parameters: one frozen dataclass, nav2_amcl names where they mean the same thing."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Literal

from raspectloc_common.mcl.motion import OdometryMotionModelParams
from raspectloc_common.mcl.resampling import KldParams
from raspectloc_common.mcl.sensors import (
    MaterialBeamModelParams,
    MaterialLabelModelParams,
    MaterialLikelihoodFieldModelParams,
    RangeBeamModelParams,
    RangeLikelihoodFieldModelParams,
)
from raspectloc_common.similarity import FUNCTIONS, SimilarityParams


@dataclass(frozen=True)
class FilterParams:
    """Settings of ``MaterialMcl``."""

    # Keys this class no longer takes, with what to do instead (``config.from_mapping``).
    REMOVED_KEYS = MappingProxyType(
        {
            "temperature": "replaced by reading_temperature, an exponent per reading",
            "independent_readings": (
                "removed: it made the tempering depend on how readings are grouped into scans; "
                "set reading_temperature = independent_readings / readings per scan (36 / 361 ~ 0.1)"
            ),
        }
    )

    particles: int = 1000
    """Particle count when not adaptive (nav2: max_particles with KLD off)."""
    kld: KldParams | None = None
    """KLD-adaptive particle count; None keeps ``particles`` fixed."""
    update_min_d: float = 0.25
    """Translation that triggers a filter update [m] (nav2: update_min_d)."""
    update_min_a: float = 0.2
    """Rotation that triggers a filter update [rad] (nav2: update_min_a)."""
    resample_ess_ratio: float = 0.5
    """Resample when the effective sample size falls below this fraction of the count."""
    alpha_slow: float = 0.0
    """Augmented MCL slow average rate (nav2: recovery_alpha_slow; 0 disables injection)."""
    alpha_fast: float = 0.0
    """Augmented MCL fast average rate (nav2: recovery_alpha_fast)."""
    eps_range: float = 0.0
    """Exponent of the range likelihood, eps_R in p = P_range^eps_R P_material^eps_m (see
    ``fusion``)."""
    eps_material: float = 1.0
    """Exponent of the material likelihood, eps_m."""
    fusion: Literal["product", "paper_sum"] = "product"
    """How the range and material likelihoods of a reading are fused: a product with the eps
    as exponents, or the paper's mixture eps_R P_range + eps_m P_material (see ``weighting``)."""
    combination: Literal["tempered_product", "sum_of_cubes"] = "tempered_product"
    """How per-reading likelihoods make a particle weight (see ``weighting``)."""
    reading_temperature: float = 0.1
    """Per-reading exponent tau of the tempered product (1 = readings independent). Applied
    per reading, so it does not depend on how a driver groups readings into scans. Chosen by
    consistency (benchmarks/reports/2026-12-17-tempering.md): 0.1 keeps the paper preset's mean
    2-D NEES at 1.30 (0.05: 0.35, under-confident; 0.2: far over-confident); the field preset
    sets 0.05 (NEES 3.42; 0.1 gives 7.32)."""
    lidar_temperature: float | None = None
    """Per-beam exponent of the tempered product for lidar beams; None: ``reading_temperature``.
    A lidar's beams are taken at one instant a few degrees apart, so they are more correlated
    than the probe's readings, and a scan has many more of them than a probe has readings
    per update: without its own tempering the lidar can outvote the materials."""
    foreign_likelihood: float = 0.2
    """Likelihood of a spectrum under the "foreign spectrum" outcome (an object not in the
    library), on the similarity's 0..1 scale: a reading whose best library likelihood is below
    it is "none of the library" and carries no material evidence. 0.2: on the CVSSP tour the
    best match is above it for 98.5 % of spectra, the second best below it for most."""
    range_model: Literal["likelihood_field", "beam"] = "likelihood_field"
    """Range sensor model (nav2: laser_model_type)."""
    material_model: Literal["beam", "likelihood_field", "label"] = "beam"
    """Material sensor model: ray-cast beam, the likelihood field (needs ranges), or labels (the
    beam model's ray cast with each reading reduced to its most likely material, judged through
    a confusion matrix: the SeDAR-style baseline)."""
    function: str = "modl2"
    """Spectral similarity function: sam, kl, wasserstein, modl2 or slk."""
    similarity: SimilarityParams = field(default_factory=SimilarityParams)
    """Constants of the similarity functions (the original's K values by default)."""
    max_range: float = 12.0
    """The probe's range [m] (nav2: laser_max_range)."""
    panorama_bins: int = 360
    """Bearing bins of the per-cell panoramas used for ray casting."""
    panorama_cache_mb: float = 64.0
    """Memory bound of the cached panoramas' rows per cache [MB] (about 1 KB per visited cell
    at 360 bins; the per-map-cell index, 4 bytes a cell, comes on top). Over it, the cells not
    under a particle are dropped before the next likelihood evaluation and cast again if
    visited again; 64 MB holds about 59,000 cells (150 m^2 of free space at 5 cm cells)."""
    motion: OdometryMotionModelParams = field(default_factory=OdometryMotionModelParams)
    """Odometry motion model noise, alpha1..alpha4."""
    range_likelihood_field: RangeLikelihoodFieldModelParams = field(
        default_factory=RangeLikelihoodFieldModelParams
    )
    """Settings of the range likelihood field model."""
    range_beam: RangeBeamModelParams = field(default_factory=RangeBeamModelParams)
    """Settings of the range beam model."""
    material_beam: MaterialBeamModelParams = field(default_factory=MaterialBeamModelParams)
    """Settings of the material beam model."""
    material_likelihood_field: MaterialLikelihoodFieldModelParams = field(
        default_factory=MaterialLikelihoodFieldModelParams
    )
    """Settings of the material likelihood field model."""
    material_label: MaterialLabelModelParams = field(default_factory=MaterialLabelModelParams)
    """Settings of the label model (its confusion matrix)."""
    odometry_buffer_s: float = 30.0
    """How much odometry history is kept to place readings by their stamps [s]."""
    recovery_sigma: tuple[float, float, float] = (1.0, 1.0, 3.14)
    """Spread [m, m, rad] around the last estimate used when all weights vanish."""
    anneal_first_update: bool = True
    """After (re)initialisation, bring the first scan in by likelihood tempering with
    Metropolis-Hastings moves (an SMC sampler, Del Moral et al. 2006) instead of one
    importance step, so a coarse start converges at once rather than over many updates."""
    anneal_max_stages: int = 20
    """Upper bound on tempering stages at the first update."""
    anneal_ess_ratio: float = 0.5
    """Each stage's temperature step keeps the effective sample size near this fraction."""
    anneal_mh_steps: int = 2
    """Metropolis-Hastings moves per stage."""
    anneal_proposal_scale: float = 0.5
    """MH random-walk step, as a fraction of the particle cloud's standard deviation."""
    probe_mount: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Pose (x, y, yaw) [m, m, rad] of the probe in the base frame (the robot description's,
    nominal): reading r is cast from particle ⊕ offset_r ⊕ (x, y, 0) along the particle's yaw
    plus the reading's bearing. Bearings are robot-frame angles (the ProbeScan contract: the
    driver's motor angle plus the mount's yaw), so the yaw is not added again; it is kept so
    that a mount is a whole pose (see ``observation``)."""
    lidar_mount: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Pose (x, y, yaw) [m, m, rad] of the lidar in the base frame (ROS: base_link -> laser):
    beam k is cast from particle ⊕ offset ⊕ mount along the sensor's yaw plus its angle
    (sensor frame, as in LidarScan)."""
    range_source: Literal["probe", "lidar", "auto"] = "auto"
    """Where the range model's ranges come from: the probe's readings, lidar scans, or auto
    (the lidar when a lidar scan is available for the update, else the probe). ``paper_sum``
    fusion pairs a range with a material likelihood per reading, so it uses the probe's."""
    lidar_beams: int = 60
    """Lidar beams used per update, evenly subsampled from the scan (nav2: max_beams)."""
    lidar_max_range: float = 12.0
    """Longest lidar range the range model trusts [m] (nav2: laser_max_range); also capped by
    each scan's own range_max."""
    lidar_max_age_s: float = 0.5
    """A lidar scan is used at an update only when it is at most this much older than the
    update's reference stamp (and never after it), and each lidar scan at most once [s]."""
    accumulate_readings: bool = False
    """Keep the readings of scans the update gate skips and use them at the next update, each
    at its own stamp (False: AMCL's gating, which throws them away, as the paper's code did)."""
    buffer_max_readings: int = 2000
    """Most readings kept between updates; the oldest are dropped first (counted)."""
    buffer_max_age_s: float = 10.0
    """Readings older than this before the newest are dropped (counted) [s]; capped at
    ``odometry_buffer_s`` (the odometry must still cover them at the update)."""
    threads: int = 0
    """Threads of the compiled kernels (ray casting, beam sums, spectrum preprocessing) on the
    thread that runs the filter; 0 = numba's default (NUMBA_NUM_THREADS, else every core). The
    test suite pins NUMBA_NUM_THREADS=1."""

    def __post_init__(self) -> None:
        if self.particles < 1:
            raise ValueError(f"particles: must be a positive count, got {self.particles}")
        if self.threads < 0:
            raise ValueError(f"threads: must be >= 0 (0 = numba's default), got {self.threads}")
        if self.update_min_d < 0 or self.update_min_a < 0:
            raise ValueError("update_min_d and update_min_a: must be >= 0")
        if not 0.0 < self.resample_ess_ratio <= 1.0:
            raise ValueError(
                f"resample_ess_ratio: must lie in (0, 1], got {self.resample_ess_ratio}"
            )
        if not (0.0 <= self.alpha_slow <= 1.0 and 0.0 <= self.alpha_fast <= 1.0):
            raise ValueError("alpha_slow and alpha_fast: must lie in [0, 1]")
        if self.alpha_slow > 0 and self.alpha_fast <= self.alpha_slow:
            raise ValueError(
                f"alpha_fast ({self.alpha_fast}) must exceed alpha_slow ({self.alpha_slow}) when injection is on"
            )
        if self.eps_range < 0 or self.eps_material < 0 or self.eps_range + self.eps_material <= 0:
            raise ValueError(
                f"eps_range ({self.eps_range}) and eps_material ({self.eps_material}): "
                "must be >= 0 with a positive sum"
            )
        if not self.reading_temperature > 0:
            raise ValueError(
                f"reading_temperature: must be positive, got {self.reading_temperature}"
            )
        if self.lidar_temperature is not None and not self.lidar_temperature > 0:
            raise ValueError(f"lidar_temperature: must be positive, got {self.lidar_temperature}")
        if not 0.0 <= self.foreign_likelihood <= 1.0:
            raise ValueError(
                f"foreign_likelihood: must lie in [0, 1], got {self.foreign_likelihood}"
            )
        if self.function not in FUNCTIONS:
            raise ValueError(
                f"function: unknown {self.function!r} (choose from {', '.join(FUNCTIONS)})"
            )
        if self.max_range <= 0:
            raise ValueError(f"max_range: must be positive, got {self.max_range}")
        if self.panorama_bins < 36:
            raise ValueError(f"panorama_bins: must be >= 36, got {self.panorama_bins}")
        if not (math.isfinite(self.panorama_cache_mb)
                and self.panorama_cache_mb * 1e6 >= 3 * self.panorama_bins):  # fmt: skip
            raise ValueError(f"panorama_cache_mb: must be finite and hold at least one "
                             f"panorama ({3 * self.panorama_bins} bytes), got "
                             f"{self.panorama_cache_mb}")  # fmt: skip
        if self.anneal_max_stages < 1 or self.anneal_mh_steps < 0:
            raise ValueError("anneal_max_stages: must be >= 1; anneal_mh_steps: must be >= 0")
        if not 0.0 < self.anneal_ess_ratio < 1.0:
            raise ValueError(f"anneal_ess_ratio: must lie in (0, 1), got {self.anneal_ess_ratio}")
        if self.anneal_proposal_scale <= 0:
            raise ValueError(
                f"anneal_proposal_scale: must be positive, got {self.anneal_proposal_scale}"
            )
        self._check_sensors()
        if any(s <= 0 for s in self.recovery_sigma):
            raise ValueError(f"recovery_sigma: must be positive, got {self.recovery_sigma}")

    def _check_sensors(self) -> None:
        for name in ("probe_mount", "lidar_mount"):
            mount = getattr(self, name)
            if len(mount) != 3 or not all(math.isfinite(float(v)) for v in mount):
                raise ValueError(f"{name}: expected (x, y, yaw) [m, m, rad], got {mount}")
            object.__setattr__(self, name, tuple(float(v) for v in mount))
        if self.range_source not in ("probe", "lidar", "auto"):
            raise ValueError(f"range_source: unknown {self.range_source!r} (probe, lidar, auto)")
        if self.range_source == "lidar" and self.fusion == "paper_sum":
            raise ValueError(
                "range_source lidar: fusion paper_sum mixes a range and a material likelihood "
                "per probe reading; use fusion product, or range_source probe"
            )
        if self.lidar_beams < 1:
            raise ValueError(f"lidar_beams: must be >= 1, got {self.lidar_beams}")
        if not 0 < self.lidar_max_range < 65.5:
            raise ValueError(
                f"lidar_max_range: must lie in (0, 65.5) m, got {self.lidar_max_range}"
            )
        if self.lidar_max_age_s < 0:
            raise ValueError(f"lidar_max_age_s: must be >= 0, got {self.lidar_max_age_s}")
        if self.buffer_max_readings < 1:
            raise ValueError(f"buffer_max_readings: must be >= 1, got {self.buffer_max_readings}")
        if not self.buffer_max_age_s > 0:
            raise ValueError(f"buffer_max_age_s: must be positive, got {self.buffer_max_age_s}")

    @property
    def probe_frame(self) -> tuple[float, float, float]:
        """(x, y, 0): the frame the probe's robot-frame bearings are measured in (see
        ``probe_mount``); readings are cast from particle ⊕ offset ⊕ probe_frame."""
        return (self.probe_mount[0], self.probe_mount[1], 0.0)

    @property
    def uses_lidar(self) -> bool:
        """Whether lidar scans can feed the range model."""
        return self.uses_range and self.range_source != "probe" and self.fusion != "paper_sum"

    def temperature_for(self, readings: int) -> float:
        """The tempered product's exponent per reading: ``reading_temperature`` whatever the
        scan's size (kept for callers of the old per-scan rule)."""
        del readings
        return self.reading_temperature

    @property
    def lidar_reading_temperature(self) -> float:
        """The tempered product's exponent per lidar beam."""
        return (
            self.reading_temperature if self.lidar_temperature is None else self.lidar_temperature
        )

    @property
    def uses_range(self) -> bool:
        return self.eps_range > 0

    @property
    def uses_material(self) -> bool:
        return self.eps_material > 0
