"""The localizer protocol: a query (ground image, tile, prior, camera) in, a fix (pose, map, confidence) out.

Every localizer — the baselines here, the seed model and anyone's plugin (:mod:`localizer.registry`) —
implements :class:`Localizer`. The records are those of :mod:`interfaces` (re-exported here): poses are
world-frame (x, y [m], yaw [rad]) in the conventions of :mod:`frames`; the probability map lies on the
tile's pixel grid. A :class:`~interfaces.Query` carries no ground truth; the one localizer that needs it,
the ``oracle`` upper bound, is :class:`Privileged`: the benchmark hands it the truth through
:func:`ask`, and marks its results as privileged.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

import frames
from errors import CvloopError
from interfaces import Fix, Pose, Query, fix_problem

__all__ = ["Fix", "Localizer", "OdometryOnly", "Oracle", "Pose", "Privileged", "Query", "ask", "ask_batch",
           "batch_size", "is_privileged", "reset"]


class Localizer(Protocol):
    """``name`` labels its results; ``localize`` answers one query. Optional: ``reset()``, called at the
    start of every episode (a localizer with memory of earlier fixes clears it there), and
    ``localize_batch(queries) -> [Fix]``, which ``cvloop eval`` calls with up to ``BATCH`` queries at once."""

    name: str

    def localize(self, q: Query) -> Fix: ...


class Privileged:
    """Base of the localizers the benchmark gives the ground truth to (the oracle upper bound): it calls
    ``localize_with_truth(q, truth)`` instead of ``localize``; every output then says ``privileged``."""

    name = "privileged"

    def localize_with_truth(self, q: Query, truth: Pose) -> Fix:
        raise NotImplementedError

    def localize(self, q: Query) -> Fix:
        raise CvloopError(f"localizer {self.name!r} needs the ground truth, which only the benchmark holds")


def is_privileged(loc) -> bool:
    """Whether the benchmark hands ``loc`` the truth (a :class:`Privileged` one, or a map product with one)."""
    return isinstance(loc, Privileged) or any(is_privileged(m) for m in getattr(loc, "members", ()))


def ask(loc, q: Query, truth: Pose) -> Fix:
    """``loc``'s answer to ``q``, checked (:func:`interfaces.fix_problem`: a malformed fix is a CvloopError
    naming the localizer); ``truth`` reaches only a privileged localizer (see :func:`is_privileged`)."""
    fix = loc.localize_with_truth(q, truth) if is_privileged(loc) else loc.localize(q)
    problem = fix_problem(fix, q.tile.shape)
    if problem:
        raise CvloopError(f"localizer {getattr(loc, 'name', type(loc).__name__)!r} {problem}")
    return fix


BATCH = 8  # queries per localize_batch call in eval


def batch_size(loc) -> int:
    """How many queries :func:`ask_batch` hands ``loc`` at once: ``BATCH`` for a localizer with a
    ``localize_batch(queries) -> [Fix]`` method (optional; not for a privileged one), else 1."""
    return BATCH if callable(getattr(loc, "localize_batch", None)) and not is_privileged(loc) else 1


def ask_batch(loc, queries: list[Query], truths: list[Pose]) -> list[Fix]:
    """:func:`ask` for several queries: one ``localize_batch`` call where ``loc`` has one (each answer
    checked), else one ``ask`` per query."""
    if batch_size(loc) == 1:
        return [ask(loc, q, t) for q, t in zip(queries, truths)]
    fixes = list(loc.localize_batch(list(queries)))
    if len(fixes) != len(queries):
        raise CvloopError(f"localizer {loc.name!r} answered {len(fixes)} fixes to {len(queries)} queries")
    for q, fix in zip(queries, fixes):
        problem = fix_problem(fix, q.tile.shape)
        if problem:
            raise CvloopError(f"localizer {loc.name!r} {problem}")
    return fixes


def reset(loc) -> None:
    """Start of an episode: ``loc.reset()`` where the localizer has one (the method is optional)."""
    fn = getattr(loc, "reset", None)
    if callable(fn):
        fn()


class OdometryOnly:
    """Never corrects: returns the prior with zero confidence (every fix is rejected)."""

    name = "odometry"

    def localize(self, q: Query) -> Fix:
        return Fix(np.asarray(q.prior_xy, float).copy(), float(q.prior_yaw_rad), 0.0)


class Oracle(Privileged):
    """The truth plus Gaussian noise: the upper bound of what a fix can do."""

    name = "oracle"

    def __init__(self, sigma_m: float = 0.3, sigma_deg: float = 0.3, seed: int = 0) -> None:
        self.sigma_m = sigma_m
        self.sigma_rad = np.radians(sigma_deg)
        self.rng = np.random.default_rng([seed, 77])

    def localize_with_truth(self, q: Query, truth: Pose) -> Fix:
        xy, yaw = truth.xy, truth.yaw_rad
        noisy = np.asarray(xy, float) + self.rng.normal(0.0, self.sigma_m, 2)
        prob = np.zeros(q.tile.shape[:2], np.float32)
        u, v = np.round(q.tile_geo.uv_from_xy(noisy)).astype(int)
        if 0 <= v < prob.shape[0] and 0 <= u < prob.shape[1]:
            prob[v, u] = 1.0
        return Fix(noisy, float(frames.wrap_pi(yaw + self.rng.normal(0.0, self.sigma_rad))), 1.0, prob)
