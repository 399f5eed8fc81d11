import numpy as np
import pytest
import yaml

from smvs_cli.core.robot import fk, fk_chain, flange_jacobian
from smvs_cli.core.spatial import inv_se3, matrix_to_compact, thetau_from_rotation


def _checks():
    from smvs_cli.config import data_dir

    entries = yaml.safe_load((data_dir() / "reference" / "check_poses.yaml").read_text())
    return [(c["q_rad"], c["F_M_E"]) for c in entries]


# conventions §2 check poses (q rounded to 0.01 rad as printed in the paper)
CHECKS = _checks()


@pytest.mark.parametrize(("q", "expected"), CHECKS)
def test_fk_reproduces_spec_check_poses(robot, q, expected):
    pose = matrix_to_compact(fk(robot, q))
    # alpha = pi and -pi are the same angle
    diff = np.asarray(pose) - np.asarray(expected)
    diff[3:] = (diff[3:] + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(diff).max() < 1e-3  # m and rad


def test_fk_chain_end_equals_fk(robot, rng):
    q = rng.uniform(-2, 2, size=(20, 6))
    np.testing.assert_allclose(fk_chain(robot, q)[:, 6], fk(robot, q), atol=1e-12)


def test_flange_jacobian_matches_finite_differences_of_fk(robot, rng):
    h = 1e-6
    for q in rng.uniform(-2.5, 2.5, size=(25, 6)):
        J = flange_jacobian(fk_chain(robot, q))
        T0 = fk(robot, q)
        J_fd = np.zeros((6, 6))
        for i in range(6):
            dq = np.zeros(6)
            dq[i] = h
            # flange motion expressed in the flange: T0^-1 T(q + dq)
            D = inv_se3(T0) @ fk(robot, q + dq)
            J_fd[:3, i] = D[:3, 3] / h
            J_fd[3:, i] = thetau_from_rotation(D[:3, :3]) / h
        np.testing.assert_allclose(J, J_fd, atol=2e-5)  # m/rad and rad/rad
