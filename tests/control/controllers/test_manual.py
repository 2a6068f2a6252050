import numpy as np
import pytest

from control.controllers.manual import ManualTorqueController, limit_radial
from tests.control.controllers.plant import make_state


def test_below_limit_passes_unchanged():
    c = ManualTorqueController(1e-5)
    assert np.array_equal(c.set_command(np.array([3e-6, -4e-6])), [3e-6, -4e-6])
    out = c.step(make_state(0.0, 0.0, 0.0, 0.0, 0.0), 0.01)
    assert np.array_equal(out.tau_body_nm, [3e-6, -4e-6])
    assert out.b_sp_w_t is None


def test_radial_limit_keeps_direction():
    c = ManualTorqueController(1e-5)
    tau = c.set_command(np.array([3e-5, -4e-5]))       # norm 5e-5 -> 1e-5
    assert np.linalg.norm(tau) == pytest.approx(1e-5, rel=1e-12)
    assert tau == pytest.approx([0.6e-5, -0.8e-5], rel=1e-12)
    assert np.array_equal(c.step(make_state(0.0, 0.0, 0.0, 0.0, 0.0), 0.01).tau_body_nm, tau)
    assert limit_radial(np.array([0.0, 2.0]), 1.0) == pytest.approx([0.0, 1.0])


@pytest.mark.parametrize("bad", [[np.nan, 0.0], [0.0, np.inf], [1e-6], [1e-6, 0.0, 0.0]])
def test_bad_command_rejected(bad):
    c = ManualTorqueController()
    c.set_command(np.array([1e-6, 0.0]))
    with pytest.raises(ValueError):
        c.set_command(np.array(bad))
    assert np.array_equal(c.command_nm, [1e-6, 0.0])     # the last good command is kept


def test_reset_zeroes_and_limit_validated():
    c = ManualTorqueController()
    c.set_command(np.array([1e-6, 1e-6]))
    c.reset()
    assert np.array_equal(c.step(make_state(0.0, 0.0, 0.0, 0.0, 0.0), 0.01).tau_body_nm, [0.0, 0.0])
    for bad in (0.0, -1e-5, np.nan):
        with pytest.raises(ValueError):
            ManualTorqueController(bad)
