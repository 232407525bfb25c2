import math

import torch

from engine.slam.pose import (
    PoseParameters,
    compose,
    constant_velocity,
    matrix_to_quaternion,
    quaternion_to_matrix,
)


def rot_z(deg: float) -> torch.Tensor:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)


def test_quaternion_of_quarter_turn_about_z_is_the_known_matrix():
    half = math.radians(45)
    q = torch.tensor([math.cos(half), 0.0, 0.0, math.sin(half)], dtype=torch.float64)
    expected = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    assert torch.allclose(quaternion_to_matrix(q), expected, atol=1e-12)
    # an unnormalised quaternion is the same rotation (the 2/|q|^2 scaling)
    assert torch.allclose(quaternion_to_matrix(3.0 * q), expected, atol=1e-12)


def test_matrix_to_quaternion_known_values_real_part_first():
    assert torch.allclose(
        matrix_to_quaternion(torch.eye(3, dtype=torch.float64)), torch.tensor([1.0, 0, 0, 0], dtype=torch.float64)
    )
    # half turn about x: w = 0, the branch where the trace formula would divide by ~0
    half_turn_x = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=torch.float64))
    assert torch.allclose(matrix_to_quaternion(half_turn_x), torch.tensor([0.0, 1.0, 0, 0], dtype=torch.float64))
    q = matrix_to_quaternion(rot_z(60))
    assert torch.allclose(
        q, torch.tensor([math.cos(math.radians(30)), 0, 0, math.sin(math.radians(30))], dtype=torch.float64)
    )


def test_quaternion_round_trip_on_random_rotations():
    g = torch.Generator().manual_seed(0)
    q = torch.randn(500, 4, generator=g, dtype=torch.float64)
    q = q / q.norm(dim=-1, keepdim=True)
    q = torch.where(q[:, :1] < 0, -q, q)
    rot = quaternion_to_matrix(q)
    assert torch.allclose(rot @ rot.transpose(-1, -2), torch.eye(3, dtype=torch.float64).expand(500, 3, 3), atol=1e-12)
    assert torch.allclose(torch.linalg.det(rot), torch.ones(500, dtype=torch.float64), atol=1e-12)
    assert torch.allclose(matrix_to_quaternion(rot), q, atol=1e-10)
    assert torch.allclose(quaternion_to_matrix(matrix_to_quaternion(rot)), rot, atol=1e-10)


def test_pose_parameters_reproduce_the_pose_and_have_two_groups():
    c2w = compose(rot_z(-130), torch.tensor([1.5, -2.0, 0.25], dtype=torch.float64))
    params = PoseParameters(c2w)
    assert torch.allclose(params.matrices()[0], c2w, atol=1e-12)
    groups = params.param_groups(lr_rot=1e-3, lr_trans=2e-3)
    assert [g["lr"] for g in groups] == [1e-3, 2e-3]
    assert groups[0]["params"][0].shape == (1, 4) and groups[1]["params"][0].shape == (1, 3)


def test_constant_velocity_on_known_matrices():
    t0 = torch.eye(4, dtype=torch.float64)
    t1 = compose(rot_z(10), torch.tensor([0.1, 0.0, 0.0], dtype=torch.float64))
    # frame 1 takes the previous pose unchanged
    assert torch.equal(constant_velocity(t0, None), t0)
    # (T1 T0^-1) T1 = T1 T1: rotation 20 degrees, translation R10 t + t
    t2 = constant_velocity(t1, t0)
    c, s = math.cos(math.radians(10)), math.sin(math.radians(10))
    assert torch.allclose(t2[:3, :3], rot_z(20), atol=1e-12)
    assert torch.allclose(t2[:3, 3], torch.tensor([0.1 + 0.1 * c, 0.1 * s, 0.0], dtype=torch.float64), atol=1e-12)
    # a pure translation keeps its step
    a = compose(torch.eye(3, dtype=torch.float64), torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64))
    b = compose(torch.eye(3, dtype=torch.float64), torch.tensor([1.5, 2.0, 2.0], dtype=torch.float64))
    assert torch.allclose(constant_velocity(b, a)[:3, 3], torch.tensor([2.0, 2.0, 1.0], dtype=torch.float64))
