"""Forward kinematics against scipy's rotations, composed independently joint by joint."""

import numpy as np
from _helpers import ORDERS, random_bvh_text
from scipy.spatial.transform import Rotation

from mrhmm import parse_bvh
from mrhmm.motion.skeleton import euler_to_matrix, forward_kinematics, forward_kinematics_numpy


def test_euler_to_matrix_matches_scipy_intrinsic(rng):
    for order in ORDERS:
        ang = rng.uniform(-180, 180, (20, 3))
        expect = Rotation.from_euler(order.upper(), ang, degrees=True).as_matrix()
        np.testing.assert_allclose(euler_to_matrix(ang, order), expect, atol=1e-12)


def scipy_fk(motion):
    """World joint positions by a per-frame loop with scipy Rotations (the oracle)."""
    skel = motion.skeleton
    out = np.zeros((motion.n_frames, skel.n_joints, 3))
    starts = skel.channel_starts
    for f in range(motion.n_frames):
        world = []
        for j, p in enumerate(skel.parents):
            chans = skel.channels[j]
            vals = motion.values[f, starts[j] : starts[j + 1]]
            rot_axes = "".join(c[0] for c in chans if c.endswith("rotation"))
            rot_vals = [v for c, v in zip(chans, vals) if c.endswith("rotation")]
            local_r = Rotation.from_euler(rot_axes.upper(), rot_vals, degrees=True)
            t = skel.offsets[j].copy()
            for c, v in zip(chans, vals):
                if c.endswith("position"):
                    t["XYZ".index(c[0])] = v
            if p < 0:
                world.append((local_r, t))
            else:
                pr, pt = world[p]
                world.append((pr * local_r, pt + pr.apply(t)))
            out[f, j] = world[-1][1]
    return out


def test_fk_matches_scipy_all_orders_rotation_first_root(rng):
    for rot_first in (False, True):
        m = parse_bvh(random_bvh_text(rng, n_joints=12, n_frames=6, rotation_first_root=rot_first))
        pos, _, _ = forward_kinematics(m.skeleton, m.values)
        np.testing.assert_allclose(pos, scipy_fk(m), atol=1e-9)


def test_fk_end_sites_follow_parent_rotation():
    text = """HIERARCHY
ROOT A
{
 OFFSET 0 0 0
 CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
 End Site
 {
  OFFSET 0 10 0
 }
}
MOTION
Frames: 1
Frame Time: 0.04
1 2 3 90 0 0
"""
    m = parse_bvh(text)
    np.testing.assert_allclose(m.end_site_positions()[0, 0], [1 - 10, 2, 3], atol=1e-12)


def test_fk_kernel_equals_the_numpy_reference(rng):
    """The compiled forward kinematics against its numpy reference: joints, End Sites and rotations, for random trees in
    every rotation order, and a skeleton with partial channels (a joint with none, one with a single rotation, a
    position channel below the root)."""
    for rot_first in (False, True):
        m = parse_bvh(random_bvh_text(rng, n_joints=14, n_frames=7, rotation_first_root=rot_first))
        for a, b in zip(forward_kinematics(m.skeleton, m.values), forward_kinematics_numpy(m.skeleton, m.values)):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-11)
    text = """HIERARCHY
ROOT A
{
 OFFSET 1 2 3
 CHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation
 JOINT B
 {
  OFFSET 0 5 0
  CHANNELS 0
  JOINT C
  {
   OFFSET 2 0 1
   CHANNELS 2 Zrotation Yposition
   End Site
   {
    OFFSET 0 3 0
   }
  }
 }
}
MOTION
Frames: 3
Frame Time: 0.04
1 2 3 10 20 30 40 7
-4 0 2 -90 5 170 -30 -2
0 0 0 0 0 0 0 0
"""
    m = parse_bvh(text)
    for a, b in zip(forward_kinematics(m.skeleton, m.values), forward_kinematics_numpy(m.skeleton, m.values)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-11)


def test_fk_refuses_values_narrower_than_the_channels():
    """The kernel reads every channel's column unchecked: a header-only motion (values (F, 0)) or too few columns is
    refused with a message, never read out of bounds."""
    import pytest

    from mrhmm import BvhError

    m = parse_bvh(random_bvh_text(np.random.default_rng(0), n_joints=4, n_frames=3))
    with pytest.raises(BvhError, match="header-only"):
        forward_kinematics(m.skeleton, np.zeros((3, 0)))
    with pytest.raises(BvhError, match=f"needs {m.skeleton.n_channels} channel values"):
        forward_kinematics(m.skeleton, m.values[:, :-1])
