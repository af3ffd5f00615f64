"""Features: Δ/Δ² windows with edge replication, unwrapping, encode/decode round trips."""

import numpy as np
import pytest
from _helpers import cmu, random_bvh_text

from mrhmm import parse_bvh, read_bvh
from mrhmm.motion.features import deltas, fit_representation, unwrap_degrees, wrap_degrees


def test_deltas_windows_and_edges(rng):
    c = rng.normal(size=(6, 2))
    o = deltas(c)
    assert o.shape == (6, 6)
    np.testing.assert_allclose(o[:, :2], c)
    t = 3
    np.testing.assert_allclose(o[t, 2:4], (c[t + 1] - c[t - 1]) / 2)
    np.testing.assert_allclose(o[t, 4:], c[t + 1] - 2 * c[t] + c[t - 1])
    # edge replication: c[-1] := c[0], c[T] := c[T-1]
    np.testing.assert_allclose(o[0, 2:4], (c[1] - c[0]) / 2)
    np.testing.assert_allclose(o[0, 4:], c[1] - c[0])
    np.testing.assert_allclose(o[-1, 4:], c[-2] - c[-1])


def test_unwrap_removes_jumps_and_centres_mean():
    a = np.array([170.0, 179.0, -175.0, -160.0, 540.0 - 360 * 2])[:, None]
    u = unwrap_degrees(a)
    assert np.all(np.abs(np.diff(u[:, 0])) < 180)
    assert -180 < u.mean() <= 180
    np.testing.assert_allclose(wrap_degrees(u), wrap_degrees(a))
    shifted = unwrap_degrees(a + 720)
    np.testing.assert_allclose(shifted, u)


@pytest.mark.parametrize("kind", ["euler", "rotvec"])
def test_encode_decode_preserves_positions(kind, rng):
    m = parse_bvh(random_bvh_text(rng, n_joints=7, n_frames=12))
    rep = fit_representation(kind, [m])
    s = rep.encode(m)
    assert s.shape == (12, rep.dim) == (12, 3 * 7 + 3)
    back = rep.decode(s, m.frame_time)
    np.testing.assert_allclose(back.positions(), m.positions(), atol=1e-8)
    assert len(rep.column_names()) == rep.dim


def test_rotvec_is_smooth_at_cmu_gimbal_lock():
    m = read_bvh(cmu("143_20"))
    m = m.select_joints(m.moving_joints())
    euler = fit_representation("euler", [m]).encode(m)
    rv = fit_representation("rotvec", [m]).encode(m)
    # the root's raw Euler angles flip near frame 49 even unwrapped; its rotation vector moves < 10° a frame
    assert np.abs(np.diff(euler[:, :3], axis=0)).max() > 90
    assert np.abs(np.diff(rv[:, :3], axis=0)).max() < 10
