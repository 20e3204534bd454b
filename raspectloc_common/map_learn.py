"""Learn the materials of an occupancy map from a mapping run with known poses.

Input: an occupancy map (a map folder whose obstacles may all be of material ``unknown``, e.g.
from ``raspectloc map import-occupancy``), a spectral library (names, spectra on one axis), and
the probe's readings placed at known poses: ``PlacedReadings`` batches, from a recording
(``recording_scans`` + ``place_readings`` with a TUM, ``loc/pose`` or ``sim/truth``
trajectory) or from a simulated ``Scenario``'s scans through the same ``place_readings``.

Per reading (``WallEvidence.add``). The reading is cast from the probe's position
(pose ⊕ (mount x, mount y, 0), along pose yaw + bearing: the filter's convention, see
``mcl.observation``) into the occupancy grid (``MaterialMap.cast_rays``). It is usable when it
carries a spectrum (and is not flagged invalid), the ray hits an occupied cell within
``max_range`` and, when the reading has a range, that range agrees with the cast one within
``range_gate_m`` (a mismatch means an object the grid lacks, or a bad pose). Its spectrum is
preprocessed and matched against the library exactly as the filter does (``Preprocessor``,
``Similarity``), and turned into the filter's material beam-model probabilities
(``MaterialBeamModel.table``: ``h (1 - p_missed) L_k + u f / 2`` for library material k, with
the outlier term u); a "new material" class gets the same formula with ``L = f``, the
``foreign_likelihood`` the filter uses for "none of the library". The log of these
probabilities is summed per hit cell: a cell's evidence.

Segments (``WallEvidence.result``), the rule:

1. each hit cell takes the class with the largest summed log probability (a library material,
   a candidate new material of rule 4, or the generic "new");
2. a segment is a connected set (8-neighbours) of hit cells of one class: a wall run is split
   where the hit spectra change (a door in a wall is its own segment);
3. a segment of fewer than ``min_segment_cells`` cells whose own evidence is not decisive (its
   tempered posterior of its class against the best neighbouring segment's class below 0.9) joins
   that neighbour (isolated misread cells do not fragment a wall); each segment's label is the
   class its pooled evidence prefers;
4. the classes include the new materials, found first: the readings unlike every library
   entry (best L < f) are clustered in arrival order (leader clustering: a reading joins the
   cluster whose mean spectrum explains it with L >= f, else starts one); each cluster of at
   least ``min_new_readings`` readings is a candidate new material, scored like a library
   entry (its mean as the spectrum; readings that matched the library count L = f for it).
   A candidate that labels no segment is dropped; the others become ``learned 1``, ... (their
   mean preprocessed spectra added to the library). Cells whose readings fit no library entry
   and no candidate (the generic "new" class) stay ``unknown``.

Confidence of a hit cell: the posterior of its label from that cell's own readings, tempered
per reading by ``confidence_temperature`` (the filter's per-reading exponent): softmax over
the classes of tau * evidence. It grows with the readings that agree and falls where a cell's
own readings disagree with its segment.

Footprint: a ray's hit cell is uncertain by about the pose error, so occupied cells within
``footprint_m`` of a hit cell (and not hit themselves) take the label, confidence and readings
of the nearest hit cell; 0 labels hit cells only. Every other occupied cell ("never observed")
keeps material ``unknown`` (no spectrum). ``LearnedMap.hits`` tells the two kinds apart.

Output (``write_learned``): the map folder (``MaterialMap.save``) plus ``learned.npz`` (arrays
(H, W) with rows growing with y, as the map's: ``confidence`` float32 in 0..1, NaN where no
label; ``readings`` int32, readings behind the cell's label; ``hits`` int32, readings whose ray
ended in that very cell; ``segment`` int32, -1 none) and ``learned.yaml`` (parameters, reading
counts, one row per segment, new materials).
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from raspectloc_common._map_learn_segments import build_map, learn_labels
from raspectloc_common.errors import MapError, TrajectoryError
from raspectloc_common.geometry import compose
from raspectloc_common.material_map import MaterialMap
from raspectloc_common.mcl.observation import Observation
from raspectloc_common.mcl.sensors import MaterialBeamModel, MaterialBeamModelParams
from raspectloc_common.similarity import FUNCTIONS, Similarity, SimilarityParams
from raspectloc_common.spectra import PreprocessingParams, Preprocessor, SpectralAxis, resample
from raspectloc_common.trajectory import Trajectory

__all__ = [
    "LEARNED_NPZ", "LEARNED_YAML", "LearnParams", "LearnedMap", "Library", "PlacedReadings",
    "ScanReadings", "WallEvidence", "batched", "build_map", "learn_map", "library_from", "library_of", "place_readings",
    "read_learned_layers", "recording_poses", "recording_scans", "write_learned",
]  # fmt: skip

log = logging.getLogger(__name__)

LEARNED_NPZ = "learned.npz"
LEARNED_YAML = "learned.yaml"
_LOG_FLOOR = 1e-300


@dataclass(frozen=True)
class LearnParams:
    """Settings of ``WallEvidence`` (``map learn``); the module docstring gives the rule."""

    function: str = "modl2"
    """Spectral similarity function (the filter's ``function``): sam, kl, wasserstein, modl2, slk."""
    similarity: SimilarityParams = field(default_factory=SimilarityParams)
    """Constants of the similarity functions (the filter's defaults)."""
    foreign_likelihood: float = 0.2
    """Likelihood of a spectrum of no library material (the filter's foreign_likelihood): the
    "new material" class's L, and the threshold of "none of the library"."""
    beam: MaterialBeamModelParams = field(default_factory=MaterialBeamModelParams)
    """The filter's material beam model (z_hit, z_rand, p_missed) the evidence is taken from."""
    max_range: float = 12.0
    """The probe's range [m]: a ray that meets no occupied cell within it is not used."""
    probe_mount: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Probe pose (x, y, yaw) in the base frame [m, m, rad] (the filter's probe_mount; the yaw
    is already in the bearings, as the ProbeScan contract says)."""
    range_gate_m: float = 0.15
    """A reading with a range is used only when it is within this of the cast range [m]."""
    max_pose_gap_s: float = 1.0
    """A reading between two poses further apart in time than this is not used [s]."""
    min_segment_cells: int = 3
    """Segments smaller than this (cells) may join a neighbouring segment (rule 3)."""
    min_new_readings: int = 5
    """Readings unlike the library a cluster needs to be a candidate new material (rule 4)."""
    footprint_m: float = 0.1
    """Occupied cells within this distance of a hit cell take its label [m]; 0: hit cells only."""
    confidence_temperature: float = 0.1
    """Per-reading exponent tau of the confidence posterior (the filter's reading_temperature)."""
    new_material_prefix: str = "learned"
    """New materials are named '<prefix> 1', '<prefix> 2', ..."""
    max_unlike_readings: int = 100_000
    """Readings unlike the library kept for clustering (memory bound; the rest are counted)."""

    def __post_init__(self) -> None:
        if self.function not in FUNCTIONS:
            raise ValueError(f"function: unknown {self.function!r} (one of {', '.join(FUNCTIONS)})")
        if not 0.0 < self.foreign_likelihood < 1.0:
            raise ValueError(
                f"foreign_likelihood: must lie in (0, 1), got {self.foreign_likelihood}"
            )
        for name in ("max_range", "range_gate_m", "max_pose_gap_s", "confidence_temperature"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        if self.footprint_m < 0:
            raise ValueError(f"footprint_m: must be >= 0, got {self.footprint_m}")
        if self.min_segment_cells < 1 or self.min_new_readings < 1 or self.max_unlike_readings < 1:
            raise ValueError(
                "min_segment_cells, min_new_readings, max_unlike_readings: must be >= 1"
            )
        if len(self.probe_mount) != 3 or not np.all(np.isfinite(self.probe_mount)):
            raise ValueError(f"probe_mount: expected (x, y, yaw), got {self.probe_mount}")
        object.__setattr__(self, "probe_mount", tuple(float(v) for v in self.probe_mount))
        if not self.new_material_prefix.strip():
            raise ValueError("new_material_prefix: must not be empty")


# ---- library -----------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Library:
    """Spectra to label with: names (M,) the material each labels, spectra (M, n) raw on
    ``axis``, a colour per name (from the map they came from), ``source`` (for messages), the
    ``SpectralLibrary`` read from a library folder (its metadata is kept when the learned map
    is saved), if any, and the library's own column names (default: ``names``)."""

    names: tuple[str, ...]
    spectra: np.ndarray
    axis: SpectralAxis
    colours: dict[str, tuple[int, int, int]] = field(default_factory=dict)
    source: str = ""
    folder_library: Any = None
    spectrum_names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not self.spectrum_names:
            object.__setattr__(self, "spectrum_names", tuple(self.names))
        if len(set(self.names)) != len(self.names) or len(self.spectrum_names) != len(self.names):
            raise ValueError(f"names: expected {len(self.spectrum_names)} distinct names, got "
                             f"{self.names}")  # fmt: skip


def library_of(m: MaterialMap) -> Library:
    """A map's own library (MaterialMap.spectra / spectrum_names / axis): each spectrum labels
    as the (first) material that uses it, with its colour, else under its column name."""
    names = list(m.spectrum_names)
    colours: dict[str, tuple[int, int, int]] = {}
    named: set[int] = set()
    for mat in m.materials:
        k = mat.spectrum
        if k is None or k in named or (mat.name in names and names.index(mat.name) != k):
            continue
        names[k] = mat.name
        colours[mat.name] = mat.colour
        named.add(k)
    return Library(tuple(names), np.array(m.spectra), m.axis, colours, str(m.source or "map"),
                   getattr(m, "library", None), tuple(m.spectrum_names))  # fmt: skip


def library_from(folder: str | Path) -> Library:
    """The library in ``folder``: a library folder (``library.yaml``, read with
    ``raspectloc_common.library.read_library``) or a map folder (its spectra)."""
    folder = Path(folder)
    if (folder / "library.yaml").is_file():
        from raspectloc_common.library import read_library

        lib = read_library(folder)
        return Library(tuple(lib.names), lib.spectra, lib.axis, {}, str(folder), lib)
    if not (folder / "map.yaml").is_file():
        raise MapError(f"--library: {folder}: neither a library folder (library.yaml) nor a map "
                       "folder (map.yaml)")  # fmt: skip
    return library_of(MaterialMap.load(folder))


# ---- readings ----------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ScanReadings:
    """One probe scan without poses: stamps (R,) [s], bearings (R,) [rad, robot frame],
    ranges (R,) [m] (NaN none), spectra (R, n) raw on ``axis``, has_spectrum (R,) bool,
    valid (R,) bool or None (all valid)."""

    stamps: np.ndarray
    bearings: np.ndarray
    ranges: np.ndarray
    spectra: np.ndarray
    has_spectrum: np.ndarray
    axis: SpectralAxis
    valid: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class PlacedReadings:
    """Readings at known poses, what ``WallEvidence`` takes: poses (R, 3) [m, m, rad] of the
    robot's base in the map frame at each reading, bearings (R,), ranges (R,), spectra (R, n)
    on ``axis``, usable (R,) bool (has a spectrum and is valid)."""

    poses: np.ndarray
    bearings: np.ndarray
    ranges: np.ndarray
    spectra: np.ndarray
    usable: np.ndarray
    axis: SpectralAxis


def place_readings(scans: Iterable[ScanReadings], poses: Trajectory, params: LearnParams,
                   counts: Counter | None = None) -> Iterator[PlacedReadings]:  # fmt: skip
    """Each scan's readings at the poses interpolated at their stamps (``Trajectory``'s linear
    rule). Readings outside the poses' time span, or between poses more than
    ``max_pose_gap_s`` apart, are dropped and counted in ``counts``."""
    counts = Counter() if counts is None else counts
    t = poses.stamps
    gaps = np.diff(t) > params.max_pose_gap_s
    for scan in scans:
        stamps = np.asarray(scan.stamps, dtype=np.float64)
        counts["readings"] += stamps.size
        inside = (stamps >= t[0]) & (stamps <= t[-1])
        hi = np.clip(np.searchsorted(t, stamps, side="right"), 1, max(1, t.size - 1))
        in_gap = np.zeros(stamps.size, bool)
        if gaps.size:
            in_gap[inside] = gaps[hi[inside] - 1]
        counts["outside_poses"] += int(np.sum(~inside))
        counts["pose_gap"] += int(np.sum(in_gap))
        keep = np.flatnonzero(inside & ~in_gap)
        if not keep.size:
            continue
        order = np.argsort(stamps[keep], kind="stable")
        keep = keep[order]
        q = np.unique(stamps[keep])  # readings of a sweep share a stamp
        at = poses.interpolate(q).poses[np.searchsorted(q, stamps[keep])]
        has = np.asarray(scan.has_spectrum, dtype=bool)
        if scan.valid is not None:
            has = has & np.asarray(scan.valid, dtype=bool)
        yield PlacedReadings(at, np.asarray(scan.bearings, float)[keep],
                             np.asarray(scan.ranges, float)[keep],
                             np.asarray(scan.spectra, float)[keep], has[keep], scan.axis)  # fmt: skip


def batched(placed: Iterable[PlacedReadings], max_readings: int = 4096) -> Iterator[PlacedReadings]:
    """``placed`` regrouped into batches of about ``max_readings`` (fewer, larger numpy calls;
    the evidence is a sum, so grouping does not change it). Batches on other axes stay apart."""
    pending: list[PlacedReadings] = []
    size = 0
    for batch in placed:
        if pending and not batch.axis.same_as(pending[0].axis):
            yield _concat(pending)
            pending, size = [], 0
        pending.append(batch)
        size += batch.usable.size
        if size >= max_readings:
            yield _concat(pending)
            pending, size = [], 0
    if pending:
        yield _concat(pending)


def _concat(parts: list[PlacedReadings]) -> PlacedReadings:
    if len(parts) == 1:
        return parts[0]
    return PlacedReadings(*(np.concatenate([getattr(b, k) for b in parts])
                            for k in ("poses", "bearings", "ranges", "spectra", "usable")),
                          parts[0].axis)  # fmt: skip


def recording_scans(path: str | Path, counts: Counter | None = None) -> Iterator[ScanReadings]:
    """The ``probe/scan`` messages of an MCAP recording as ``ScanReadings`` (laser off: all
    readings invalid)."""
    from raspectloc_common import keys
    from raspectloc_common.recording import iter_messages

    for item in iter_messages(path, keys=(keys.PROBE_SCAN,)):
        msg = item.message
        valid = np.ones(msg.bearings.size, bool) if msg.valid is None else msg.valid.copy()
        if msg.laser_power_mw <= 0:
            valid[:] = False
        if counts is not None:
            counts["scans"] += 1
        yield ScanReadings(msg.stamps_ns / 1e9, msg.bearings, msg.ranges, msg.spectra,
                           msg.has_spectrum, msg.axis, valid)  # fmt: skip


def recording_poses(path: str | Path, key: str) -> Trajectory:
    """The poses on ``key`` (``loc/pose``: PoseEstimate, ``sim/truth``: Truth) of a recording,
    by header stamp; repeated or out-of-order stamps dropped. TrajectoryError when < 2."""
    from raspectloc_common.recording import iter_messages

    stamps, poses = [], []
    for item in iter_messages(path, keys=(key,)):
        msg = item.message
        stamps.append(msg.header.stamp_ns / 1e9)
        poses.append((msg.pose.x, msg.pose.y, msg.pose.yaw))
    t = np.array(stamps)
    order = np.argsort(t, kind="stable")
    t, p = t[order], np.array(poses).reshape(-1, 3)[order]
    keep = np.ones(t.size, bool)
    keep[1:] = np.diff(t) > 0
    if keep.sum() < 2:
        raise TrajectoryError(
            f"{path}: --poses {key}: {len(stamps)} pose messages on {key}, need at least 2 "
            "(give the poses as a TUM file with --poses FILE, or choose another key)"
        )
    return Trajectory(t[keep], p[keep], f"{path}:{key}")


# ---- evidence ----------------------------------------------------------------------------------
class WallEvidence:
    """Per occupied cell of ``grid_map``: the summed log beam-model probability of the readings
    that hit it under each library material and "new" (module docstring). ``add`` batches,
    then ``result``. ``counts`` says what happened to every reading."""

    def __init__(self, grid_map: MaterialMap, library: Library, params: LearnParams | None = None,
                 preprocessing: PreprocessingParams | None = None) -> None:  # fmt: skip
        if not grid_map.occupied.any():
            raise MapError(f"{grid_map.source or 'map'}: no occupied cells: nothing to learn "
                           "materials for (is it the occupancy map of the mapping run?)")  # fmt: skip
        self.map, self.library = grid_map, library
        self.params = params or LearnParams()
        self.pre = Preprocessor(preprocessing or PreprocessingParams(), library.axis)
        self.m = len(library.names)
        self.sim = None
        if self.m:
            lib = self.pre.apply(np.array(library.spectra))
            self.sim = Similarity(self.params.function, lib, library.axis, self.params.similarity)
        self.cells = np.flatnonzero(grid_map.occupied.ravel())
        self.index = np.full(grid_map.occupied.size, -1, np.int64)
        self.index[self.cells] = np.arange(self.cells.size)
        self.evidence = np.zeros((self.cells.size, self.m + 1))
        self.hits = np.zeros(self.cells.size, np.int64)
        self.unlike_cells: list[np.ndarray] = []  # per batch: compact cell of each reading
        self.unlike_spectra: list[np.ndarray] = []  # per batch: its preprocessed spectrum
        self.counts: Counter = Counter()
        p = self.params
        self._model = MaterialBeamModel(grid_map, p.beam, p.max_range, p.foreign_likelihood)

    def add(self, batch: PlacedReadings) -> None:
        """Cast ``batch``'s usable readings and add their evidence to the cells they hit."""
        c, p = self.counts, self.params
        use = np.asarray(batch.usable, dtype=bool)
        c["placed"] += use.size
        c["no_spectrum_or_invalid"] += int(np.sum(~use))
        if not use.any():
            return
        spectra = self._on_library_axis(batch.spectra[use], batch.axis)
        poses = batch.poses[use]
        origins = compose(poses, np.array([p.probe_mount[0], p.probe_mount[1], 0.0]))[:, :2]
        hits = self.map.cast_rays(origins, poses[:, 2] + batch.bearings[use], p.max_range)
        hit = hits.cell[:, 0] >= 0
        ranges = batch.ranges[use]
        off = hit & np.isfinite(ranges) & (np.abs(ranges - hits.range) > p.range_gate_m)
        c["no_wall_in_range"] += int(np.sum(~hit))
        c["range_mismatch"] += int(off.sum())
        ok = hit & ~off
        if not ok.any():
            return
        processed = self.pre.apply(spectra[ok])
        flat = ~np.any(processed > 0, axis=1)
        c["flat_after_preprocessing"] += int(flat.sum())
        processed, cells = processed[~flat], hits.cell[ok][~flat]
        idx = self.index[cells[:, 1] * self.map.width + cells[:, 0]]
        lik = (self.sim.likelihood(processed, validate=False) if self.sim is not None
               else np.zeros((idx.size, 0)))  # fmt: skip
        np.add.at(self.evidence, idx, np.log(np.maximum(self.table(lik), _LOG_FLOOR)))
        np.add.at(self.hits, idx, 1)
        c["used"] += int(idx.size)
        unlike = np.flatnonzero(lik.max(axis=1, initial=0.0) < p.foreign_likelihood)
        c["used_unlike_library"] += int(unlike.size)
        room = p.max_unlike_readings - sum(a.size for a in self.unlike_cells)
        c["unlike_not_kept"] += max(0, unlike.size - room)
        unlike = unlike[: max(room, 0)]
        if unlike.size:
            self.unlike_cells.append(idx[unlike])
            self.unlike_spectra.append(processed[unlike].astype(np.float32))

    def _on_library_axis(self, spectra: np.ndarray, axis: SpectralAxis) -> np.ndarray:
        if axis.same_as(self.library.axis):
            return spectra
        try:
            return resample(spectra, axis, self.library.axis)
        except ValueError as err:
            raise MapError(f"readings: field 'axis' ({axis.min:g}-{axis.max:g} cm^-1) does not "
                           f"cover the library's ({self.library.source}): {err}") from err  # fmt: skip

    def table(self, lik: np.ndarray) -> np.ndarray:
        """(k, M + 1) the filter's beam-model probability of each reading under each library
        material and, last, under a new material (its likelihood taken as foreign_likelihood)."""
        k = lik.shape[0]
        f = np.full((k, 1), self.params.foreign_likelihood)
        obs = Observation(np.zeros((k, 3)), np.zeros(k), np.full(k, np.nan), np.ones(k, bool),
                          np.hstack([lik, f]))  # fmt: skip
        return self._model.table(obs)[:, 1:]

    def result(self) -> LearnedMap:
        """The learned map (see the module docstring); MapError when no reading was usable."""
        if not self.counts["used"]:
            detail = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in sorted(self.counts.items())
                               if v)  # fmt: skip
            raise MapError(f"no usable reading hit the occupancy map ({detail or 'no readings'}): "
                           "check the poses, the probe's range and mount")  # fmt: skip
        return learn_labels(self)


@dataclass(frozen=True, eq=False)
class LearnedMap:
    """``map``: the learned MaterialMap; arrays (H, W), rows growing with y: ``confidence``
    (0..1, NaN unlabelled), ``readings`` (behind the label), ``hits`` (rays ending in the cell),
    ``segment`` (-1 none); ``segments`` and ``new_materials``: rows for the report; ``counts``:
    what happened to the readings."""

    map: MaterialMap
    confidence: np.ndarray
    readings: np.ndarray
    hits: np.ndarray
    segment: np.ndarray
    segments: list[dict[str, Any]]
    new_materials: list[dict[str, Any]]
    counts: dict[str, int]

    def labelled(self) -> np.ndarray:
        """(H, W) bool: occupied cells with a learned material (not unknown)."""
        return np.isfinite(self.confidence) & (self.map.material_id >= 0)


def learn_map(grid_map: MaterialMap, library: Library, batches: Iterable[PlacedReadings],
              params: LearnParams | None = None,
              preprocessing: PreprocessingParams | None = None) -> LearnedMap:  # fmt: skip
    """Learn ``grid_map``'s materials from ``batches`` (module docstring); the map is unchanged."""
    evidence = WallEvidence(grid_map, library, params, preprocessing)
    for batch in batched(batches):
        evidence.add(batch)
    return evidence.result()


def write_learned(result: LearnedMap, out: str | Path, about: dict[str, Any] | None = None) -> Path:
    """Save the map folder ``out`` plus learned.npz and learned.yaml (``about``: extra fields)."""
    import yaml

    out = Path(out)
    result.map.save(out)
    doc = {**(about or {}), "readings": dict(result.counts),
           "new_materials": result.new_materials, "segments": result.segments}  # fmt: skip
    try:
        np.savez_compressed(out / LEARNED_NPZ, confidence=result.confidence.astype(np.float32),
                            readings=result.readings.astype(np.int32),
                            hits=result.hits.astype(np.int32),
                            segment=result.segment.astype(np.int32))  # fmt: skip
        text = "# raspectloc map learn: what the learned labels rest on (learned.npz: per cell)\n"
        (out / LEARNED_YAML).write_text(text + yaml.safe_dump(doc, sort_keys=False), "utf-8")
    except OSError as err:
        raise MapError(f"{out}: cannot write: {err.strerror or err}") from err
    return out


def read_learned_layers(folder: str | Path, m: MaterialMap) -> dict[str, np.ndarray]:
    """learned.npz of map folder ``folder`` (written by ``map learn``), checked against ``m``."""
    path = Path(folder) / LEARNED_NPZ
    if not path.is_file():
        raise MapError(f"{path}: no such file: the confidence layer comes from "
                       "`raspectloc map learn` (this map was not learned)")  # fmt: skip
    try:
        with np.load(path) as data:
            layers = {k: np.array(data[k]) for k in ("confidence", "readings", "hits", "segment")}
    except (OSError, ValueError, KeyError) as err:
        raise MapError(f"{path}: cannot read the learned layers: {err}") from err
    for name, a in layers.items():
        if a.shape != (m.height, m.width):
            raise MapError(f"{path}: field {name!r} has shape {a.shape}, but the map is "
                           f"{m.height} x {m.width} cells (rows x columns)")  # fmt: skip
    return layers
