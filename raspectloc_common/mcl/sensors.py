"""Sensor models: per particle and reading, the likelihood of the reading.

Every model returns ``P`` of shape (N, R): the likelihood of reading r from particle i, a
normalised probability (or density) of what the reading observed under what the particle
expects, mixed with the model's own outlier term. Factors that are the same for every particle
(the unknown normaliser of a spectrum density, for instance) are left out, since they cancel in
the weights. A reading a model cannot judge gets P = 1 for every particle: no evidence. The
filter multiplies the models, ``P_range^eps_range * P_material^eps_material`` (see ``weighting``).

Models and their normalisation:
- ``RangeLikelihoodFieldModel``: density over the returned range z in [0, max_range) [1/m],
  ``z_hit N(d(z); 0, sigma_hit) + z_rand / max_range`` with d the end point's distance to the
  nearest obstacle surface (half a cell less than the cell-centre distance, on both sides of the
  surface, so it is small at a wall's face and grows into its interior). Along a beam that meets
  one surface the Gaussian integrates to about 1, so the density integrates to about 1 (Thrun
  et al. 2005, 6.4, with the Gaussian as a density, not nav2's unscaled exp). No-return readings
  are skipped (P = 1), as in Thrun's Table 6.3 and nav2.
- ``RangeBeamModel``: z_hit / z_short / z_rand densities on [0, max_range) plus the
  probability of no return (z_max, and the hit Gaussian's mass beyond max_range); the Gaussian
  is truncated at 0 and the exponential normalised on [0, expected) (Thrun et al. 2005, 6.3), so
  the density integrates to 1 together with the no-return probability.
- ``MaterialBeamModel``: ray cast to the first obstacle; the outcome (no spectrum, or a spectrum
  with its library likelihoods) under that obstacle's material, mixed with an unexpected object
  (paper Eq. 12 with a normalised outcome distribution; see ``MaterialBeamModel.table``).
- ``MaterialLabelModel``: the beam model's ray cast, but the reading reduced to a discrete
  label (its most likely library material, or no spectrum) judged through a confusion matrix
  P(label | material): the SeDAR-style baseline, and what the paper's own code fed its filter.
- ``MaterialLikelihoodFieldModel``: with a measured range, the materials near the end point
  from per-material distance fields, each weighting its library likelihood; no ray casting
  (paper Eq. 13, never implemented by the original authors).

Spectrum evidence. ``L_rk`` (the similarity likelihood of reading r's spectrum under library
spectrum k, 0..1) is read as the density of the spectrum under material k up to one factor
shared by every k. The "foreign spectrum" outcome (an object whose spectrum is not in the
library) has the constant density ``foreign_likelihood`` on the same scale: a spectrum is more
likely foreign than material k when L_rk < foreign_likelihood. A reading whose best L_rk is below
it is "none of the library": the filter marks it as carrying no material evidence (the same
P for every particle), never a vote for the nearest material. Likelihoods are never normalised
across materials.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from raspectloc_common.material_map import MaterialMap
from raspectloc_common.mcl._kernels import available as _compiled
from raspectloc_common.mcl.observation import Observation, reading_poses
from raspectloc_common.mcl.panorama import PanoramaCache


class ScanGeometry:
    """Per-update geometry shared by the models: sensor poses, ray casts, end points.

    Each part is computed once, on first use, for particles ``poses`` (N, 3); ``cache`` holds
    the panoramas the rays are read from (its range is the sensor's).
    """

    def __init__(self, poses: np.ndarray, obs: Observation, cache: PanoramaCache):
        self.poses = poses
        self.obs = obs
        self.cache = cache

    @cached_property
    def origins(self) -> np.ndarray:
        """(N, 3) the sensor pose per particle when every reading shares one (``simultaneous``):
        the particle itself when that pose is the base frame's."""
        origin = self.obs.origin
        if not np.any(origin):
            return self.poses
        return reading_poses(self.poses, origin[None, :])[:, 0, :]

    @cached_property
    def reading_poses(self) -> np.ndarray:
        """(N, R, 3) sensor pose per particle and reading."""
        if self.obs.simultaneous:
            return np.broadcast_to(
                self.origins[:, None, :], (self.poses.shape[0], self.obs.count, 3)
            )
        return reading_poses(self.poses, self.obs.offsets)

    @cached_property
    def beam_angles(self) -> np.ndarray:
        """(N, R) world bearing of each beam [rad]."""
        return self.reading_poses[..., 2] + self.obs.bearings

    @cached_property
    def slots(self) -> np.ndarray:
        """Panorama row of each beam's origin cell (the sensor's, not the particle's): (N, 1)
        when readings share the sensor pose, else (N, R)."""
        if self.obs.simultaneous:
            return self.cache.slots(self.origins[:, :2])[:, None]
        return self.cache.slots(self.reading_poses[..., :2])

    @cached_property
    def ray_material(self) -> np.ndarray:
        """(N, R) material of the first obstacle within the cache range (-1: none)."""
        return self.cache.gather_material(self.slots, self.beam_angles)

    @cached_property
    def ray_range(self) -> np.ndarray:
        """(N, R) range [m] to the first obstacle (inf: none within the cache range)."""
        return self.cache.gather_range(self.slots, self.beam_angles)

    def field_at_end_points(self, field: np.ndarray, outside: float) -> np.ndarray:
        """(N, R) values of a per-cell field (H, W) at the beams' end points; ``outside``
        where the range is NaN or the end point is off the map."""
        if self.obs.simultaneous and _compiled:
            from raspectloc_common.mcl._kernels import field_at_end_points

            grid = self.cache.map
            return field_at_end_points(
                field, grid.origin[0], grid.origin[1], grid.resolution,
                np.ascontiguousarray(self.origins), self.obs.bearings, self.obs.ranges, outside,
            )  # fmt: skip
        return field_lookup(self.cache.map, field, self.end_points, outside)

    @cached_property
    def end_points(self) -> np.ndarray:
        """(N, R, 2) world end point of each beam at its measured range (NaN range -> NaN)."""
        r = self.obs.ranges
        angles = self.beam_angles
        xy = self.reading_poses[..., :2]
        return np.stack([xy[..., 0] + r * np.cos(angles), xy[..., 1] + r * np.sin(angles)], axis=-1)


def field_lookup(
    grid_map: MaterialMap, field: np.ndarray, xy: np.ndarray, outside: float
) -> np.ndarray:
    """Values of a (H, W) field at world points ``xy`` (..., 2); ``outside`` off the map or NaN."""
    flat = xy.reshape(-1, 2)
    finite = np.all(np.isfinite(flat), axis=1)
    cells = grid_map.world_to_cell(np.where(finite[:, None], flat, 0.0))
    inside = finite & grid_map.in_bounds(cells)
    values = np.full(flat.shape[0], outside, dtype=np.float64)
    values[inside] = field[cells[inside, 1], cells[inside, 0]]
    return values.reshape(xy.shape[:-1])


@dataclass(frozen=True)
class RangeLikelihoodFieldModelParams:
    """Range likelihood field (nav2_amcl names); z_hit and z_rand are normalised to sum 1."""

    z_hit: float = 0.95
    """Weight of the Gaussian end-point density."""
    z_rand: float = 0.05
    """Weight of the uniform random-measurement density 1 / max_range."""
    sigma_hit: float = 0.05
    """Std of the end point's distance to the nearest obstacle surface [m]."""

    def __post_init__(self) -> None:
        _check_mixture(self.z_hit, self.z_rand)
        if self.sigma_hit <= 0:
            raise ValueError(f"sigma_hit: must be positive, got {self.sigma_hit}")


_SQRT_2PI = float(np.sqrt(2.0 * np.pi))


class RangeLikelihoodFieldModel:
    """P = z_hit N(d_surface(end); 0, sigma_hit) + z_rand / max_range [1/m] for returned ranges."""

    def __init__(
        self, grid_map: MaterialMap, params: RangeLikelihoodFieldModelParams, max_range: float
    ):
        self.max_range = float(max_range)
        self.params = params
        self.map = grid_map
        z_hit, z_rand = _normalised(params.z_hit, params.z_rand)
        self._rand = z_rand / self.max_range
        d = surface_distance(grid_map)
        self._field = (
            z_hit * np.exp(-0.5 * (d / params.sigma_hit) ** 2) / (params.sigma_hit * _SQRT_2PI)
        )
        self._terms: dict[Hashable, tuple[np.ndarray, float]] = {}

    def probabilities(self, geometry: ScanGeometry) -> np.ndarray:
        ranges = geometry.obs.ranges
        usable = np.isfinite(ranges) & (ranges < self.max_range)
        hit = geometry.field_at_end_points(self._field, outside=0.0)
        return np.where(usable[None, :], hit + self._rand, 1.0)

    def summed(
        self, geometry: ScanGeometry, terms: Callable[[np.ndarray], np.ndarray], key: Hashable
    ) -> np.ndarray | None:
        """sum_r terms(P_ir) over the returned readings (N,), or None without numba.

        The same sum as ``terms(probabilities(geometry)).sum(axis=1)``, in one compiled pass:
        ``terms`` (a function of P alone, e.g. eps log P) is applied once to the field's cells
        and kept under ``key``; each reading's end point is fixed in the particle's frame.
        """
        if not _compiled:
            return None
        from raspectloc_common.mcl._kernels import sum_field_at_end_points

        obs = geometry.obs
        usable = np.isfinite(obs.ranges) & (obs.ranges < self.max_range)
        cached = self._terms.get(key)
        if cached is None:
            off_map, no_evidence = terms(np.array([self._rand, 1.0]))
            cached = self._terms[key] = (terms(self._field + self._rand), off_map, no_evidence)
        cells, outside, no_evidence = cached
        offsets, bearings, z = obs.offsets[usable], obs.bearings[usable], obs.ranges[usable]
        c, s = np.cos(offsets[:, 2] + bearings), np.sin(offsets[:, 2] + bearings)
        ends = np.column_stack([offsets[:, 0] + z * c, offsets[:, 1] + z * s])
        grid = self.map
        sums = sum_field_at_end_points(
            cells, grid.origin[0], grid.origin[1], grid.resolution,
            np.ascontiguousarray(geometry.poses), ends, float(outside),
        )  # fmt: skip
        # Readings without a return count as P = 1: terms(1) is 0 for the tempered product of
        # likelihoods, not for every fusion and combination (1 for the sum of cubes).
        unusable = int(usable.size - usable.sum())
        return sums + unusable * float(no_evidence) if unusable else sums


def surface_distance(grid_map: MaterialMap) -> np.ndarray:
    """(H, W) [m]: distance from each cell centre to the nearest free/occupied boundary.

    Cell-centre distances to the nearest cell of the other kind, less half a cell (exact for a
    boundary along the grid), so a wall's face lies at 0 and its interior is as far as the
    free side: an end point deep inside an obstacle is as unlikely as one deep in free space.
    """
    from scipy.ndimage import distance_transform_edt  # lazy: the probe has no scipy

    occupied = grid_map.occupied
    if not occupied.any():
        return np.full(occupied.shape, np.inf)
    to_obstacle = grid_map.distance_to_obstacle()
    to_free = distance_transform_edt(occupied) * grid_map.resolution if (~occupied).any() else 0.0
    d = np.where(occupied, to_free, to_obstacle)
    return np.maximum(d - 0.5 * grid_map.resolution, 0.0)


@dataclass(frozen=True)
class RangeBeamModelParams:
    """Range beam model (nav2_amcl names); the four weights are normalised to sum 1."""

    z_hit: float = 0.8
    """Weight of the Gaussian about the ray-cast range."""
    z_short: float = 0.05
    """Weight of the exponential short-reading term (unmapped obstacles)."""
    z_max: float = 0.05
    """Probability of no return (max-range reading) whatever the map says."""
    z_rand: float = 0.1
    """Weight of the uniform random-reading density 1 / max_range."""
    sigma_hit: float = 0.05
    """Std of the range about the ray-cast range [m]."""
    lambda_short: float = 0.1
    """Rate of the exponential short-reading term [1/m]."""

    def __post_init__(self) -> None:
        _check_mixture(self.z_hit, self.z_short, self.z_max, self.z_rand)
        if self.sigma_hit <= 0 or self.lambda_short <= 0:
            raise ValueError("sigma_hit and lambda_short: must be positive")


class RangeBeamModel:
    """Density [1/m] of a returned range z < max_range, or probability of no return.

    hit: z_hit N(z; z*, sigma) / (1 - Phi(-z* / sigma)), z* the ray-cast range clipped to
    max_range (the Gaussian truncated at 0; its mass beyond max_range is a no return);
    short: z_short lambda exp(-lambda z) / (1 - exp(-lambda z*)) for z < z*; rand:
    z_rand / max_range. No return (NaN or >= max_range): z_max + z_hit's mass beyond max_range.
    """

    def __init__(self, grid_map: MaterialMap, params: RangeBeamModelParams, max_range: float):
        from scipy.special import ndtr  # lazy: the probe has no scipy

        self.max_range = float(max_range)
        del grid_map  # ray casts come through ScanGeometry
        self.params = params
        self._ndtr = ndtr
        self._w = _normalised(params.z_hit, params.z_short, params.z_max, params.z_rand)

    def probabilities(self, geometry: ScanGeometry) -> np.ndarray:
        p, (w_hit, w_short, w_max, w_rand) = self.params, self._w
        z = geometry.obs.ranges[None, :]
        returned = np.isfinite(z) & (z < self.max_range)
        z = np.where(returned, z, 0.0)
        expected = np.minimum(geometry.ray_range, self.max_range)
        sig, lam = p.sigma_hit, p.lambda_short
        eta = 1.0 / np.maximum(1.0 - self._ndtr(-expected / sig), 1e-300)
        hit = w_hit * eta * np.exp(-0.5 * ((z - expected) / sig) ** 2) / (sig * _SQRT_2PI)
        short_mass = -np.expm1(-lam * expected)
        short = np.where(
            (z < expected) & (short_mass > 0),
            w_short * lam * np.exp(-lam * z) / np.maximum(short_mass, 1e-300),
            0.0,
        )
        density = hit + short + w_rand / self.max_range
        no_return = w_max + w_hit * eta * self._ndtr((expected - self.max_range) / sig)
        return np.where(returned, density, no_return)


@dataclass(frozen=True)
class MaterialBeamModelParams:
    """Material beam model: the outcome under the hit material, mixed with an unexpected object.

    z_hit and z_rand are normalised to sum 1."""

    z_hit: float = 0.9
    """Weight of the outcome the map predicts for the first obstacle on the ray."""
    z_rand: float = 0.1
    """Weight of an unexpected object (unmapped clutter, wrong labels), whatever the map says:
    a foreign spectrum or no spectrum with equal odds."""
    p_unexpected: float = 0.05
    """Probability of a spectrum where the map expects nothing within range."""
    p_missed: float = 0.05
    """Probability of no spectrum where the map expects a material within range."""

    def __post_init__(self) -> None:
        _check_mixture(self.z_hit, self.z_rand)
        for name in ("p_unexpected", "p_missed"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name}: must lie in [0, 1], got {getattr(self, name)}")


class MaterialBeamModel:
    def __init__(
        self,
        grid_map: MaterialMap,
        params: MaterialBeamModelParams,
        max_range: float,
        foreign_likelihood: float = 0.2,
    ):
        self.max_range = float(max_range)
        del grid_map
        self.params = params
        self.foreign_likelihood = float(foreign_likelihood)

    def table(self, obs: Observation) -> np.ndarray:
        """(R, M + 1): P(reading r | first obstacle of category c); c = 0 none, c = k + 1 material k.

        With h = z_hit, u = z_rand (normalised), f = foreign_likelihood and L the library
        likelihoods; a spectrum's densities share one unknown factor, dropped:

        ============  ===========================  ==================================
        expected      spectrum                     no spectrum
        ============  ===========================  ==================================
        material k    h (1 - p_missed) L_rk + u f/2    h p_missed + u/2
        nothing       h p_unexpected f + u f/2         h (1 - p_unexpected) + u/2
        ============  ===========================  ==================================

        Each expected category's outcomes sum to 1 (a library density, like the foreign
        one, integrates to the shared factor). Rows without material evidence (laser off,
        flagged invalid, none of the library) are 1. The model is categorical: each beam's
        probability is one entry of this small table, indexed by ``categories``.
        """
        p = self.params
        h, u = _normalised(p.z_hit, p.z_rand)
        f = self.foreign_likelihood
        has = obs.has_spectrum[:, None]
        m = obs.material_likelihood.shape[1]
        table = np.empty((obs.count, m + 1))
        table[:, :1] = np.where(
            has, h * p.p_unexpected * f + u * f / 2, h * (1 - p.p_unexpected) + u / 2
        )
        table[:, 1:] = np.where(
            has, h * (1 - p.p_missed) * obs.material_likelihood + u * f / 2, h * p.p_missed + u / 2
        )
        table[~obs.evidence] = 1.0
        return table

    @staticmethod
    def categories(geometry: ScanGeometry) -> np.ndarray:
        """(N, R) table column of each beam: its first obstacle's material + 1 (0 = none)."""
        # The cache's range is the probe's, so "no hit" already means "nothing within range".
        return geometry.ray_material + 1

    def probabilities(self, geometry: ScanGeometry) -> np.ndarray:
        table = self.table(geometry.obs)
        return table[np.arange(geometry.obs.count)[None, :], self.categories(geometry)]

    @classmethod
    def summed(cls, geometry: ScanGeometry, per_beam: np.ndarray) -> np.ndarray:
        """sum_r per_beam[r, category_ir] (N,) for a (R, M + 1) table derived from ``table``."""
        obs = geometry.obs
        if obs.simultaneous:
            slots = geometry.slots[:, 0]
            total = geometry.cache.sum_simultaneous(
                slots, geometry.origins[:, 2], obs.bearings, per_beam
            )
            if total is not None:
                return total
        else:
            total = geometry.cache.sum_offsets(geometry.poses, obs.offsets, obs.bearings, per_beam)
            if total is not None:
                return total
        return sum_rows(per_beam, cls.categories(geometry))


def reading_labels(obs: Observation) -> np.ndarray:
    """(R,) the discrete label a label-reporting probe gives each reading: 0 no spectrum, k + 1
    the most likely library material k (argmax of the likelihoods), -1 no material evidence
    (laser off, flagged invalid, none of the library)."""
    labels = np.where(obs.has_spectrum, 1 + np.argmax(obs.material_likelihood, axis=1), 0)
    if obs.material_likelihood.shape[1] == 0:
        labels = np.zeros(obs.count, dtype=np.int64)
    return np.where(obs.evidence, labels, -1)


@dataclass(frozen=True)
class MaterialLabelModelParams:
    """Discrete label model (SeDAR's, and what the paper's own implementation fed its filter):
    the reading's most likely library material (or "no spectrum") under the first obstacle on
    the ray, through a confusion matrix, mixed with an unexpected object. z's normalised."""

    z_hit: float = 0.9
    """Weight of the label the confusion matrix predicts for the first obstacle on the ray."""
    z_rand: float = 0.1
    """Weight of a label drawn uniformly, whatever the map says (unmapped clutter, wrong labels)."""
    confusion: tuple[tuple[float, ...], ...] | None = None
    """(M + 1) x (M + 1) P(label | expected): row 0 nothing within range, row k + 1 library
    material k; column 0 no spectrum, column l + 1 label l. Rows are normalised. Measured from
    simulated readings (``raspectloc_common.labels.measure_confusion``); None builds one from
    ``accuracy``, ``p_unexpected`` and ``p_missed``."""
    accuracy: float = 0.8
    """Without ``confusion``: P(the right label | a spectrum of a library material)."""
    p_unexpected: float = 0.05
    """Without ``confusion``: P(a spectrum | nothing within range)."""
    p_missed: float = 0.05
    """Without ``confusion``: P(no spectrum | a material within range)."""

    def __post_init__(self) -> None:
        _check_mixture(self.z_hit, self.z_rand)
        for name in ("accuracy", "p_unexpected", "p_missed"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name}: must lie in [0, 1], got {getattr(self, name)}")
        if self.confusion is not None:
            rows = np.asarray(self.confusion, dtype=np.float64)
            if rows.ndim != 2 or rows.shape[0] != rows.shape[1] or rows.shape[0] < 2:
                raise ValueError(
                    f"confusion: expected a square matrix of (materials + 1) rows, got shape {rows.shape}"
                )
            if not np.all(np.isfinite(rows)) or np.any(rows < 0):
                raise ValueError("confusion: entries must be finite and >= 0")
            empty = np.flatnonzero(rows.sum(axis=1) <= 0)
            if empty.size:
                raise ValueError(f"confusion: row {int(empty[0])} sums to 0")

    def matrix(self, materials: int) -> np.ndarray:
        """The (M + 1, M + 1) row-normalised confusion matrix for a library of ``materials``."""
        m = materials
        if self.confusion is not None:
            c = np.asarray(self.confusion, dtype=np.float64)
            if c.shape != (m + 1, m + 1):
                raise ValueError(
                    f"confusion: the library has {m} materials, so {m + 1} x {m + 1} entries "
                    f"(row and column 0: nothing / no spectrum); got {c.shape[0]} x {c.shape[1]}"
                )
            return c / c.sum(axis=1, keepdims=True)
        c = np.empty((m + 1, m + 1))
        c[0, 0] = 1.0 - self.p_unexpected
        c[0, 1:] = self.p_unexpected / max(m, 1)
        seen = 1.0 - self.p_missed
        c[1:, 0] = self.p_missed
        wrong = seen * (1.0 - self.accuracy) / (m - 1) if m > 1 else 0.0
        c[1:, 1:] = wrong
        c[np.arange(1, m + 1), np.arange(1, m + 1)] = seen * (self.accuracy if m > 1 else 1.0)
        return c


class MaterialLabelModel(MaterialBeamModel):
    """P(label_r | first obstacle c) = z_hit C[c, label_r] + z_rand / (M + 1); the label is the
    reading's argmax library material or "no spectrum" (``reading_labels``). A categorical
    model on the beam model's ray casts; only the table differs."""

    def __init__(self, grid_map: MaterialMap, params: MaterialLabelModelParams, max_range: float):
        self.max_range = float(max_range)
        self.params = params
        self.confusion = params.matrix(grid_map.spectra.shape[0])

    def table(self, obs: Observation) -> np.ndarray:
        h, u = _normalised(self.params.z_hit, self.params.z_rand)
        k = self.confusion.shape[0]
        labels = reading_labels(obs)
        table = h * self.confusion[:, np.maximum(labels, 0)].T + u / k
        table[labels < 0] = 1.0
        return table


@dataclass(frozen=True)
class MaterialLikelihoodFieldModelParams:
    """Material likelihood field (paper Eq. 13): needs measured ranges; z's normalised."""

    z_hit: float = 0.9
    """Weight of the materials near the end point."""
    z_rand: float = 0.1
    """Weight of an unexpected object (a foreign spectrum) whatever the map says."""
    sigma_hit: float = 0.05
    """Std of the end point's distance to the nearest cell of a material [m]."""

    def __post_init__(self) -> None:
        _check_mixture(self.z_hit, self.z_rand)
        if self.sigma_hit <= 0:
            raise ValueError(f"sigma_hit: must be positive, got {self.sigma_hit}")


class MaterialLikelihoodFieldModel:
    """P = z_hit [sum_k a_k L_rk + (1 - sum_k a_k) f] + z_rand f for a reading with a spectrum
    and a range, f = foreign_likelihood.

    a_k = g_k / max(1, sum_j g_j), g_k = exp(-d_k(end)^2 / 2 sigma^2): how much the end point
    lies on material k; away from every material the surface is unmapped (foreign). The
    spectrum likelihoods L are never normalised across materials. Other readings: P = 1.
    """

    def __init__(
        self,
        grid_map: MaterialMap,
        params: MaterialLikelihoodFieldModelParams,
        max_range: float,
        foreign_likelihood: float = 0.2,
    ):
        self.max_range = float(max_range)
        self.params = params
        self.map = grid_map
        self.foreign_likelihood = float(foreign_likelihood)
        m = grid_map.spectra.shape[0]
        fields = np.zeros((m, grid_map.height, grid_map.width), dtype=np.float32)
        for k in range(m):
            if np.any(grid_map.material_id == k):
                d = grid_map.distance_to_material(k)
                fields[k] = np.exp(-0.5 * (d / params.sigma_hit) ** 2)
        fields /= np.maximum(fields.sum(axis=0), 1.0)
        # (H, W, M): one gather per end point fetches every material's value.
        self._fields = np.ascontiguousarray(np.moveaxis(fields, 0, -1))

    def probabilities(self, geometry: ScanGeometry) -> np.ndarray:
        h, u = _normalised(self.params.z_hit, self.params.z_rand)
        f = self.foreign_likelihood
        obs = geometry.obs
        usable = (
            obs.evidence
            & obs.has_spectrum
            & np.isfinite(obs.ranges)
            & (obs.ranges < self.max_range)
        )
        end = geometry.end_points.reshape(-1, 2)
        finite = np.all(np.isfinite(end), axis=1)
        cells = self.map.world_to_cell(np.where(finite[:, None], end, 0.0))
        inside = finite & self.map.in_bounds(cells)
        values = np.zeros((end.shape[0], self._fields.shape[-1]), dtype=np.float64)
        values[inside] = self._fields[cells[inside, 1], cells[inside, 0]]
        n, r = geometry.end_points.shape[:2]
        values = values.reshape(n, r, -1)
        on_library = np.einsum("nrm,rm->nr", values, obs.material_likelihood)
        prob = h * (on_library + (1.0 - values.sum(axis=-1)) * f) + u * f
        return np.where(usable[None, :], prob, 1.0)


def sum_rows(table: np.ndarray, category: np.ndarray) -> np.ndarray:
    """sum_r table[r, category[i, r]] (N,) for table (R, K) and category (N, R)."""
    if _compiled:
        from raspectloc_common.mcl._kernels import sum_rows as compiled

        return compiled(np.ascontiguousarray(table), np.ascontiguousarray(category))
    return table[np.arange(table.shape[0])[None, :], category].sum(axis=1)


def _check_mixture(*weights: float) -> None:
    if any(w < 0 for w in weights) or sum(weights) <= 0:
        raise ValueError(f"mixture weights: must be >= 0 with a positive sum, got {weights}")


def _normalised(*weights: float) -> tuple[float, ...]:
    total = float(sum(weights))
    return tuple(float(w) / total for w in weights)
