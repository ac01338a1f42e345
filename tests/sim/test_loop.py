"""The loop's core (sim.loop.LoopCore) driven directly: fixes asked for without the truth, a confident fix
taken by the fusion, a weak one rejected under replace, and a fix that was not asked for ignored."""

import dataclasses
import math

import numpy as np
import pytest

from interfaces import Fix, Query
from sim.loop import LoopCore
from tests.worlds import small


def _to_next_fix(core, obs, info):
    while not obs.fix_due:
        obs, info, done = core.step(None)
        assert not done
    return obs, info


def test_the_core_asks_without_the_truth_and_takes_or_rejects_each_answer():
    sc = small(route={"length_m": 200.0}, localization={"every_m": 5.0, "fusion": "replace",
                                                         "confidence_threshold": 0.5})
    core = LoopCore(sc, images="on_fix")
    try:
        obs, info = core.reset(np.random.default_rng(1))
        with pytest.raises(ValueError, match="no fix is due"):
            core.query(obs)
        obs, info = _to_next_fix(core, obs, info)
        q = core.query(obs)
        assert isinstance(q, Query) and {f.name for f in dataclasses.fields(Query)}.isdisjoint({"truth", "pose"})
        assert np.array_equal(q.prior_xy, obs.prior.xy) and q.ground.shape[2] == 3
        assert q.tile.shape[:2] == (sc.sensors.tile_px,) * 2 and q.rotation_range_deg == sc.prior.rotation_noise_deg
        truth = info.truth
        # A confident answer 1 m east of the truth: accepted, the estimate is it moved by one odometry step.
        obs, after, _ = core.step(Fix(truth.xy + np.array([1.0, 0.0]), truth.yaw_rad, 0.9))
        assert after.fix_applied is True and core.counts.accepted == core.counts.attempted == 1
        assert math.hypot(*after.fix_error[:2]) == pytest.approx(1.0, abs=1e-9) and after.fix_error[2] == 0.0
        moved = np.linalg.norm(after.estimate.xy - (truth.xy + np.array([1.0, 0.0])))
        assert moved <= sc.route.speed_mps * core.dt_s + 0.05
        # A weak answer (below the threshold) is rejected: the estimate is dead-reckoned through it.
        obs, info = _to_next_fix(core, obs, info)
        before = core.estimate.copy()
        obs, weak, _ = core.step(Fix(info.truth.xy + np.array([5.0, 5.0]), info.truth.yaw_rad, 0.1))
        assert weak.fix_applied is False and core.counts.rejected == 1 and core.counts.attempted == 2
        assert np.linalg.norm(weak.estimate.xy - before.xy) <= sc.route.speed_mps * core.dt_s + 0.05
        # An answer when none was asked for (the next fix is 5 m on) is not a fix.
        assert not obs.fix_due
        obs, ignored, _ = core.step(Fix(info.truth.xy + 9.0, 0.0, 1.0))
        assert ignored.fix_applied is None and ignored.fix_error is None and core.counts.attempted == 2
    finally:
        core.close()
