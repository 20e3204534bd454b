"""Sensor models: per particle and reading, the probability of the reading.

Every model returns ``P`` of shape (N, R): the probability of reading r from particle i. The
filter combines them as ``eps_range * P_range + eps_material * P_material`` (see ``weighting``).
A reading a model cannot judge (a range model on a reading without a range) gets P = 1, which
is a constant across particles and so carries no information.

Models:
- ``RangeLikelihoodFieldModel``: Gaussian on the distance from the beam end point to the
  nearest obstacle, plus z_rand (Thrun et al. 2005, 6.4; nav2 "likelihood_field").
- ``RangeBeamModel``: z_hit / z_short / z_max / z_rand mixture around the ray-cast range
  (Thrun et al. 2005, 6.3; nav2 "beam").
- ``MaterialBeamModel``: ray cast to the first obstacle; the likelihood of the reading's
  spectrum under that obstacle's material (RaSpectLoc, paper Eq. 12).
- ``MaterialLikelihoodFieldModel``: with a measured range, the end point's likelihood from
  per-material distance fields weighted by the spectral likelihoods; no ray casting (paper
  Eq. 13, never implemented by the original authors).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from raspectloc_common.material_map import MaterialMap
from raspectloc_common.mcl._kernels import available as _compiled
from raspectloc_common.mcl.observation import Observation, reading_poses
from raspectloc_common.mcl.panorama import PanoramaCache


class ScanGeometry:
    """Per-update geometry shared by the models: reading poses, ray casts, end points.

    Each part is computed once, on first use, for particles ``poses`` (N, 3).
    """

    def __init__(self, poses: np.ndarray, obs: Observation, cache: PanoramaCache):
        self.poses = poses
        self.obs = obs
        self.cache = cache

    @cached_property
    def reading_poses(self) -> np.ndarray:
        """(N, R, 3) probe pose per particle and reading."""
        if self.obs.simultaneous:
            return np.broadcast_to(self.poses[:, None, :], (self.poses.shape[0], self.obs.count, 3))
        return reading_poses(self.poses, self.obs.offsets)

    @cached_property
    def beam_angles(self) -> np.ndarray:
        """(N, R) world bearing of each beam [rad]."""
        return self.reading_poses[..., 2] + self.obs.bearings

    @cached_property
    def slots(self) -> np.ndarray:
        """Panorama row of each beam's origin cell: (N, 1) when readings share the pose, else (N, R)."""
        if self.obs.simultaneous:
            return self.cache.slots(self.poses[:, :2])[:, None]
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
                np.ascontiguousarray(self.poses), self.obs.bearings, self.obs.ranges, outside,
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
    """Range likelihood field (nav2_amcl names)."""

    z_hit: float = 0.95
    """Weight of the Gaussian end-point term."""
    z_rand: float = 0.05
    """Weight of the uniform random-measurement term."""
    sigma_hit: float = 0.05
    """Std of the end-point distance [m]."""

    def __post_init__(self) -> None:
        _check_mixture(self.z_hit, self.z_rand)
        if self.sigma_hit <= 0:
            raise ValueError(f"sigma_hit: must be positive, got {self.sigma_hit}")


class RangeLikelihoodFieldModel:
    def __init__(
        self, grid_map: MaterialMap, params: RangeLikelihoodFieldModelParams, max_range: float
    ):
        self.max_range = float(max_range)
        self.params = params
        self.map = grid_map
        distance = grid_map.distance_to_obstacle()
        self._field = np.exp(-0.5 * (distance / params.sigma_hit) ** 2)

    def probabilities(self, geometry: ScanGeometry) -> np.ndarray:
        p = self.params
        ranges = geometry.obs.ranges
        usable = np.isfinite(ranges) & (ranges < self.max_range)
        gauss = geometry.field_at_end_points(self._field, outside=0.0)
        prob = p.z_hit * gauss + p.z_rand / self.max_range
        return np.where(usable[None, :], prob, 1.0)


@dataclass(frozen=True)
class RangeBeamModelParams:
    """Range beam model (nav2_amcl names)."""

    z_hit: float = 0.8
    """Weight of the Gaussian about the ray-cast range."""
    z_short: float = 0.05
    """Weight of the exponential short-reading term (unmapped obstacles)."""
    z_max: float = 0.05
    """Weight of max-range readings."""
    z_rand: float = 0.1
    """Weight of the uniform random-reading term."""
    sigma_hit: float = 0.05
    """Std of the range about the ray-cast range [m]."""
    lambda_short: float = 0.1
    """Rate of the exponential short-reading term [1/m]."""

    def __post_init__(self) -> None:
        _check_mixture(self.z_hit, self.z_short, self.z_max, self.z_rand)
        if self.sigma_hit <= 0 or self.lambda_short <= 0:
            raise ValueError("sigma_hit and lambda_short: must be positive")


class RangeBeamModel:
    def __init__(self, grid_map: MaterialMap, params: RangeBeamModelParams, max_range: float):
        self.max_range = float(max_range)
        del grid_map  # ray casts come through ScanGeometry
        self.params = params

    def probabilities(self, geometry: ScanGeometry) -> np.ndarray:
        p = self.params
        z = geometry.obs.ranges[None, :]
        expected = np.minimum(geometry.ray_range, self.max_range)
        measured = np.where(np.isfinite(z), np.minimum(z, self.max_range), self.max_range)
        prob = (
            p.z_hit
            * np.exp(-0.5 * ((measured - expected) / p.sigma_hit) ** 2)
            / (p.sigma_hit * np.sqrt(2 * np.pi))
        )
        short = measured < expected
        prob = prob + np.where(
            short, p.z_short * p.lambda_short * np.exp(-p.lambda_short * measured), 0.0
        )
        prob = prob + np.where(measured >= self.max_range, p.z_max, 0.0)
        return prob + p.z_rand / self.max_range


@dataclass(frozen=True)
class MaterialBeamModelParams:
    """Material beam model: the hit material's spectral likelihood, mixed with z_rand."""

    z_hit: float = 0.9
    """Weight of the spectral likelihood of the expected material."""
    z_rand: float = 0.1
    """Weight of the constant random-reading term (unmapped clutter, wrong labels)."""
    p_unexpected: float = 0.05
    """Likelihood of a spectrum where the map expects nothing within range."""
    p_missed: float = 0.05
    """Likelihood of no spectrum where the map expects a material within range."""

    def __post_init__(self) -> None:
        _check_mixture(self.z_hit, self.z_rand)
        for name in ("p_unexpected", "p_missed"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name}: must lie in [0, 1], got {getattr(self, name)}")


class MaterialBeamModel:
    def __init__(self, grid_map: MaterialMap, params: MaterialBeamModelParams, max_range: float):
        self.max_range = float(max_range)
        del grid_map
        self.params = params

    def table(self, obs: Observation) -> np.ndarray:
        """(R, M + 1): P(reading r | first obstacle of category c); c = 0 none, c = k + 1 material k.

        The model is categorical: each beam's probability is one entry of this small table,
        indexed by ``categories``; the spectra were compared with the library once per reading.
        """
        p = self.params
        m = obs.material_likelihood.shape[1]
        table = np.empty((obs.count, m + 1))
        table[:, 0] = np.where(obs.has_spectrum, p.p_unexpected, 1.0)
        table[:, 1:] = np.where(obs.has_spectrum[:, None], obs.material_likelihood, p.p_missed)
        return p.z_hit * table + p.z_rand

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
                slots, geometry.poses[:, 2], obs.bearings, per_beam
            )
            if total is not None:
                return total
        return sum_rows(per_beam, cls.categories(geometry))


@dataclass(frozen=True)
class MaterialLikelihoodFieldModelParams:
    """Material likelihood field (paper Eq. 13): needs measured ranges."""

    z_hit: float = 0.9
    """Weight of the spectral-likelihood-weighted material fields at the end point."""
    z_rand: float = 0.1
    """Weight of the constant random-reading term."""
    sigma_hit: float = 0.05
    """Std of the end point's distance to the nearest cell of a material [m]."""

    def __post_init__(self) -> None:
        _check_mixture(self.z_hit, self.z_rand)
        if self.sigma_hit <= 0:
            raise ValueError(f"sigma_hit: must be positive, got {self.sigma_hit}")


class MaterialLikelihoodFieldModel:
    """P = z_hit * sum_k w_rk exp(-d_k(end)^2 / 2 sigma^2) + z_rand, w_r = L_r / sum(L_r)."""

    def __init__(
        self, grid_map: MaterialMap, params: MaterialLikelihoodFieldModelParams, max_range: float
    ):
        self.max_range = float(max_range)
        self.params = params
        self.map = grid_map
        m = grid_map.spectra.shape[0]
        fields = np.zeros((m, grid_map.height, grid_map.width), dtype=np.float32)
        for k in range(m):
            if np.any(grid_map.material_id == k):
                d = grid_map.distance_to_material(k)
                fields[k] = np.exp(-0.5 * (d / params.sigma_hit) ** 2)
        # (H, W, M): one gather per end point fetches every material's value.
        self._fields = np.ascontiguousarray(np.moveaxis(fields, 0, -1))

    def probabilities(self, geometry: ScanGeometry) -> np.ndarray:
        p = self.params
        obs = geometry.obs
        usable = obs.has_spectrum & np.isfinite(obs.ranges) & (obs.ranges < self.max_range)
        lik = obs.material_likelihood
        totals = lik.sum(axis=1, keepdims=True)
        weights = np.divide(lik, totals, out=np.zeros_like(lik), where=totals > 0)
        end = geometry.end_points.reshape(-1, 2)
        finite = np.all(np.isfinite(end), axis=1)
        cells = self.map.world_to_cell(np.where(finite[:, None], end, 0.0))
        inside = finite & self.map.in_bounds(cells)
        values = np.zeros((end.shape[0], weights.shape[1]), dtype=np.float64)
        values[inside] = self._fields[cells[inside, 1], cells[inside, 0]]
        n, r = geometry.end_points.shape[:2]
        mixed = np.einsum("nrm,rm->nr", values.reshape(n, r, -1), weights)
        prob = p.z_hit * mixed + p.z_rand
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
