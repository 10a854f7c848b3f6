"""QNetwork: output shapes of every variant, input handling, the per-quantile dueling sum, seeding."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from qrkit.agents.networks import QNetwork, conv_output_size, parameter_count, q_values


def batch(size: int = 3, *, seed: int = 0, camera: bool = True):
    generator = torch.Generator().manual_seed(seed)
    image = torch.randint(0, 256, (size, 4, 80, 80), dtype=torch.uint8, generator=generator) if camera else None
    scan = 0.1 + 9.9 * torch.rand(size, 180, generator=generator)
    goal = torch.stack(
        (42 * torch.rand(size, generator=generator), math.pi * (2 * torch.rand(size, generator=generator) - 1)),
        dim=1,
    )
    return image, scan, goal


def test_conv_geometry():
    # 80 -> (80 - 8) / 4 + 1 = 19 -> (19 - 4) // 2 + 1 = 8 -> 8 - 3 + 1 = 6.
    assert conv_output_size(80) == 6
    net = QNetwork()
    assert net.feature_dim == 64 * 6 * 6 + 64 + 3
    print(f"paper net: {parameter_count(net)} parameters")


@pytest.mark.parametrize(("camera", "lidar"), [(True, True), (True, False), (False, True)],
                         ids=["camera+lidar", "camera", "lidar"])
@pytest.mark.parametrize("dueling", [True, False], ids=["dueling", "single"])
@pytest.mark.parametrize("quantiles", [30, 1])
def test_output_shape(camera, lidar, dueling, quantiles):
    net = QNetwork(use_camera=camera, use_lidar=lidar, dueling=dueling, quantiles=quantiles)
    image, scan, goal = batch(3, camera=camera)
    z = net(image, scan if lidar else None, goal)
    assert z.shape == (3, 11, quantiles) and z.dtype == torch.float32
    assert torch.isfinite(z).all()
    assert q_values(z).shape == (3, 11)
    torch.testing.assert_close(q_values(z), z.mean(-1))
    assert (net.camera is not None) == camera and (net.lidar is not None) == lidar
    assert net.feature_dim == camera * 64 * 6 * 6 + lidar * 64 + 3
    assert (net.value_head is not None) == dueling == (net.advantage_head is not None)
    assert (net.q_head is not None) == (not dueling)


def test_image_handling():
    net = QNetwork()
    image, scan, goal = batch(2)
    with pytest.raises(TypeError, match="uint8"):
        net(image.float() / 255, scan, goal)
    with pytest.raises(ValueError):
        net(None, scan, goal)
    # The conv branch sees pixels scaled into [0, 1].
    seen = {}
    net.camera[0].register_forward_hook(lambda module, inputs, output: seen.update(x=inputs[0]))
    net(torch.full_like(image, 255), scan, goal)
    assert seen["x"].dtype == torch.float32 and torch.all(seen["x"] == 1.0)
    # Lidar-only ignores whatever image it is given.
    lidar = QNetwork(use_camera=False)
    torch.testing.assert_close(lidar(None, scan, goal), lidar(image, scan, goal))
    # Camera-only ignores the scan, and needs the image.
    camera = QNetwork(use_lidar=False)
    torch.testing.assert_close(camera(image, None, goal), camera(image, scan, goal))
    with pytest.raises(ValueError, match="image"):
        camera(None, scan, goal)
    with pytest.raises(ValueError, match="scan"):
        net(image, None, goal)
    with pytest.raises(ValueError, match="sensor"):
        QNetwork(use_camera=False, use_lidar=False)


def test_scan_enters_the_lstm_as_scaled_chunks():
    net = QNetwork(use_camera=False)
    _, scan, goal = batch(2, camera=False)
    seen = {}
    net.lidar.register_forward_hook(lambda module, inputs, output: seen.update(x=inputs[0]))
    net(None, scan, goal)
    assert seen["x"].shape == (2, 18, 10)
    torch.testing.assert_close(seen["x"], scan.view(2, 18, 10) / 10.0)
    with pytest.raises(ValueError, match="divide"):
        QNetwork(scan_chunk=7)


def test_bearing_is_continuous_across_the_wrap():
    net = QNetwork(use_camera=False)
    _, scan, goal = batch(1, camera=False)
    behind_left = torch.tensor([[5.0, math.pi]])
    behind_right = torch.tensor([[5.0, -math.pi]])
    ahead = torch.tensor([[5.0, 0.0]])
    torch.testing.assert_close(net(None, scan, behind_left), net(None, scan, behind_right))
    assert not torch.allclose(net(None, scan, behind_left), net(None, scan, ahead))


def test_dueling_with_hand_set_heads():
    # Zero the last layers' weights: V and A are then their biases, whatever the input.
    actions, quantiles = 3, 4
    net = QNetwork(actions=actions, quantiles=quantiles, use_camera=False)
    value_bias = torch.tensor([-2.0, -1.0, 1.0, 2.0])  # a spread distribution, the same for all actions
    advantage_bias = torch.tensor([[1.0, 2.0, 3.0, 4.0], [0.0, 0.0, 0.0, 0.0], [5.0, -1.0, 0.0, 2.0]])
    with torch.no_grad():
        net.value_head[2].weight.zero_()
        net.value_head[2].bias.copy_(value_bias)
        net.advantage_head[2].weight.zero_()
        net.advantage_head[2].bias.copy_(advantage_bias.reshape(-1))
    _, scan, goal = batch(2, camera=False)
    z = net(None, scan, goal)
    assert z.shape == (2, actions, quantiles)
    # Z = V + A - mean_a A, per quantile (eq. 6): mean_a A = (2, 1/3, 1, 2).
    expected = value_bias + advantage_bias - torch.tensor([2.0, 1 / 3, 1.0, 2.0])  # (A, N)
    torch.testing.assert_close(z, expected.expand(2, actions, quantiles))
    # The action mean of each quantile is V_i, and V_i differs across i: a spread distribution.
    torch.testing.assert_close(z.mean(1), value_bias.expand(2, quantiles))
    assert z.mean(1)[0].unique().numel() == quantiles

    # Zero advantages: every action carries the value's distribution.
    with torch.no_grad():
        net.advantage_head[2].bias.zero_()
    torch.testing.assert_close(net(None, scan, goal), value_bias.expand(2, actions, quantiles))


def test_dueling_identity_with_trained_like_weights():
    # With arbitrary weights the action mean of Z is exactly the value stream, per quantile.
    torch.manual_seed(1)
    net = QNetwork(quantiles=5)
    captured = {}
    net.value_head.register_forward_hook(lambda module, inputs, output: captured.update(v=output))
    z = net(*batch(4))
    torch.testing.assert_close(z.mean(1), captured["v"])


@pytest.mark.parametrize("kwargs", [{}, {"use_camera": False, "dueling": False, "quantiles": 1}])
def test_every_parameter_gets_a_gradient(kwargs):
    torch.manual_seed(0)
    net = QNetwork(**kwargs)
    image, scan, goal = batch(4, camera=net.use_camera)
    z = net(image, scan, goal)
    # A random projection: sum(Z) would cancel the centred advantages.
    (z * torch.randn_like(z)).sum().backward()
    for name, parameter in net.named_parameters():
        assert parameter.grad is not None and parameter.grad.abs().sum() > 0, name


def test_same_seed_same_network():
    def build(seed):
        torch.manual_seed(seed)
        return QNetwork()

    first, second, other = build(7), build(7), build(8)
    for (name, a), (_, b) in zip(first.state_dict().items(), second.state_dict().items()):
        assert torch.equal(a, b), name
    inputs = batch(2)
    assert torch.equal(first(*inputs), second(*inputs))
    assert not torch.equal(first(*inputs), other(*inputs))


def test_parameter_count_of_the_paper_net():
    net = QNetwork()
    conv = (4 * 32 * 64 + 32) + (32 * 64 * 16 + 64) + (64 * 64 * 9 + 64)
    lstm = 4 * 64 * (10 + 64) + 2 * 4 * 64
    features = 2304 + 64 + 3
    value = (features * 256 + 256) + (256 * 30 + 30)
    advantage = (features * 256 + 256) + (256 * 330 + 330)
    assert parameter_count(net) == conv + lstm + value + advantage == 1_404_424


def test_real_env_observation(paper_env):
    obs, _ = paper_env.reset(seed=0)
    net = QNetwork(actions=paper_env.action_space.n, scan_range_max=paper_env.config.lidar.range_max)
    tensors = {key: torch.from_numpy(np.asarray(value))[None] for key, value in obs.items()}
    z = net(tensors["image"], tensors["scan"], tensors["goal"])
    assert z.shape == (1, paper_env.action_space.n, 30)
    assert torch.isfinite(z).all()


def test_the_output_is_the_same_with_and_without_gradients():
    # The camera input takes another memory layout without gradients (see _camera_features);
    # acting and the target pass must see the very numbers the gradient pass sees.
    torch.manual_seed(0)
    net = QNetwork()
    image = torch.randint(0, 256, (8, 4, 80, 80), dtype=torch.uint8)
    scan, goal = torch.rand(8, 180) * 10, torch.rand(8, 2)
    with torch.no_grad():
        without = net(image, scan, goal)
    assert torch.equal(without, net(image, scan, goal).detach())
