"""Contact correction: the hands meet the ball at contact, smoothly, and nothing far from contact moves."""

import numpy as np
import pytest

from mrhmm import MrhmmError
from mrhmm.catch.contact import correct_contact
from mrhmm.catch.generate import generate_catch
from mrhmm.catch.hands import hand_points
from mrhmm.eval.metrics import mean_abs_jerk


@pytest.fixture
def model(builtin_model):
    return builtin_model


def test_hands_meet_the_ball(model):
    factors = {"catch_x": -20.0, "catch_y": 150.0, "catch_z": 50.0}
    plain = generate_catch(model, factors)
    fixed = generate_catch(model, factors, contact_ik=True)
    catch = np.array([-20.0, 150.0, fixed.factors["catch_z"]])
    c = fixed.contact_frame
    before = np.linalg.norm(hand_points(plain.motion)[c].mean(axis=0) - catch)
    after = np.linalg.norm(hand_points(fixed.motion)[c].mean(axis=0) - catch)
    assert before > 1.0 and after < 0.1
    # the hands keep their separation, far frames are untouched, and the motion stays as smooth
    gap = lambda g: np.linalg.norm(np.diff(hand_points(g.motion)[c], axis=0))
    assert abs(gap(fixed) - gap(plain)) < 0.5
    np.testing.assert_allclose(fixed.motion.values[: c - 25], plain.motion.values[: c - 25], atol=1e-3)
    assert mean_abs_jerk(fixed.motion) < 1.1 * mean_abs_jerk(plain.motion)
    np.testing.assert_allclose(fixed.ball[c], catch, atol=1e-6)


def test_needs_hands_and_keep(model):
    gen = generate_catch(model, frames=100)
    with pytest.raises(MrhmmError, match="keep"):
        correct_contact(gen.motion, [s for s in gen.segments if s.name != "keep"], np.zeros(3))
