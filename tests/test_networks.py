"""QNetwork: output shapes of every variant, the extractors and their inputs, the head at τ, the per-quantile
dueling sum, seeding."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
import torch

from qrkit import kernels
from qrkit.agents.agent import build_network
from qrkit.agents.config import AgentConfig
from qrkit.agents.losses import quantile_midpoints
from qrkit.agents.networks import (
    EXTRACTORS,
    CameraExtractor,
    GoalExtractor,
    LidarExtractor,
    QNetwork,
    conv_output_size,
    parameter_count,
    q_values,
)
from qrkit.config import preset

PAPER = preset("paper")


def network(observation: str = "camera+lidar", **agent) -> QNetwork:
    """The network an agent config gives on the paper's task (Table III's sizes unless told)."""
    return build_network(AgentConfig(observation=observation, **agent), PAPER)


def extractors(observation: str = "camera+lidar") -> dict:
    config = AgentConfig(observation=observation)
    return {name: EXTRACTORS[name].from_config(config, PAPER) for name in config.sensors}


def batch(size: int = 3, *, seed: int = 0) -> dict[str, torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    image = torch.randint(0, 256, (size, 4, 80, 80), dtype=torch.uint8, generator=generator)
    scan = 0.1 + 9.9 * torch.rand(size, 180, generator=generator)
    goal = torch.stack(
        (42 * torch.rand(size, generator=generator), math.pi * (2 * torch.rand(size, generator=generator) - 1)),
        dim=1,
    )
    return {"image": image, "scan": scan, "goal": goal}


def run(net: QNetwork, observation: dict[str, torch.Tensor]) -> torch.Tensor:
    return net(observation, quantile_midpoints(net.quantiles))


def test_conv_geometry():
    # 80 -> (80 - 8) / 4 + 1 = 19 -> (19 - 4) // 2 + 1 = 8 -> 8 - 3 + 1 = 6.
    assert conv_output_size(80) == 6
    net = network()
    assert net.feature_dim == 64 * 6 * 6 + 64 + 3
    print(f"paper net: {parameter_count(net)} parameters")


@pytest.mark.parametrize("observation", ["camera+lidar", "camera", "lidar"])
@pytest.mark.parametrize("algo", ["qr-d3qn", "qr-dqn", "d3qn", "dqn"])
def test_output_shape(observation, algo):
    net = network(observation, algo=algo)
    dueling, quantiles = algo.endswith("d3qn"), 30 if algo.startswith("qr-") else 1
    z = run(net, batch(3))
    assert z.shape == (3, 11, quantiles) and z.dtype == torch.float32
    assert torch.isfinite(z).all()
    assert q_values(z).shape == (3, 11)
    torch.testing.assert_close(q_values(z), z.mean(-1))
    camera, lidar = "camera" in observation, "lidar" in observation
    assert net.sensors == (*observation.split("+"), "goal")
    assert net.keys == (*(("image",) if camera else ()), *(("scan",) if lidar else ()), "goal")
    assert isinstance(getattr(net, "camera", None), CameraExtractor) == camera
    assert isinstance(getattr(net, "lidar", None), LidarExtractor) == lidar
    assert isinstance(net.goal, GoalExtractor)
    assert net.feature_dim == camera * 64 * 6 * 6 + lidar * 64 + 3
    assert (net.value_head is not None) == dueling == (net.advantage_head is not None)
    assert (net.q_head is not None) == (not dueling)


def test_state_dict_names_and_order():
    # The names and order of the weights the checkpoints hold (the extractors in sensor order, then
    # the two streams): the layout from before sensors were parts, so older checkpoints load.
    names = list(network().state_dict())
    assert names == [
        *(f"camera.{i}.{kind}" for i in (0, 2, 4) for kind in ("weight", "bias")),
        "lidar.weight_ih_l0", "lidar.weight_hh_l0", "lidar.bias_ih_l0", "lidar.bias_hh_l0",
        *(f"{head}.{i}.{kind}" for head in ("value_head", "advantage_head") for i in (0, 2)
          for kind in ("weight", "bias")),
    ]
    assert list(network("lidar", algo="dqn").state_dict())[4:] == [
        f"q_head.{i}.{kind}" for i in (0, 2) for kind in ("weight", "bias")]


def test_the_head_reads_tau_off_its_quantile_function():
    # N = 4 outputs θ_i hold [i/4, (i + 1)/4): τ = 0, 0.3, 0.49, 0.5, 0.99, 1 fall on outputs 0, 1, 1, 2, 3, 3.
    torch.manual_seed(0)
    net = network("lidar", quantiles=4)
    observation = batch(2)
    z = run(net, observation)  # (B, A, 4) at the midpoints
    at = net(observation, torch.tensor([0.0, 0.3, 0.49, 0.5, 0.99, 1.0]))
    torch.testing.assert_close(at, z[:, :, [0, 1, 1, 2, 3, 3]], rtol=0, atol=0)


def test_image_handling():
    net = network()
    observation = batch(2)
    with pytest.raises(TypeError, match="uint8"):
        run(net, {**observation, "image": observation["image"].float() / 255})
    # The conv layers see pixels scaled into [0, 1].
    seen = {}
    net.camera[0].register_forward_hook(lambda module, inputs, output: seen.update(x=inputs[0]))
    run(net, {**observation, "image": torch.full_like(observation["image"], 255)})
    assert seen["x"].dtype == torch.float32 and torch.all(seen["x"] == 1.0)


def test_each_network_reads_its_sensors_keys():
    observation = batch(2)
    # Lidar-only reads no image, camera-only no scan: what else the observation holds is not looked at.
    lidar, camera = network("lidar"), network("camera")
    without_image = {key: observation[key] for key in ("scan", "goal")}
    torch.testing.assert_close(run(lidar, without_image), run(lidar, observation))
    without_scan = {key: observation[key] for key in ("image", "goal")}
    torch.testing.assert_close(run(camera, without_scan), run(camera, observation))
    with pytest.raises(ValueError, match="'image'"):
        run(camera, without_image)
    with pytest.raises(ValueError, match="'scan'"):
        run(network(), without_scan)
    with pytest.raises(ValueError, match="sensor"):
        QNetwork({}, actions=11, quantiles=30, dueling=True, hidden=256)


def test_scan_enters_the_lstm_as_scaled_chunks():
    torch.manual_seed(0)
    lidar = extractors("lidar")["lidar"]
    scan = batch(2)["scan"]
    # The LSTM itself, run on 18 steps of 10 beams scaled by the range limit: its last hidden state.
    _, (h_n, _) = torch.nn.LSTM.forward(lidar, scan.view(2, 18, 10) / 10.0)
    torch.testing.assert_close(lidar(scan), h_n[-1], rtol=0, atol=0)
    assert lidar(scan).shape == (2, lidar.features) == (2, 64)
    with pytest.raises(ValueError, match="divide"):
        LidarExtractor(beams=180, chunk=7, range_max=10.0, hidden=64)


def test_bearing_is_continuous_across_the_wrap():
    net = network("lidar")
    scan = batch(1)["scan"]

    def toward(bearing: float) -> torch.Tensor:
        return run(net, {"scan": scan, "goal": torch.tensor([[5.0, bearing]])})

    torch.testing.assert_close(toward(math.pi), toward(-math.pi))  # behind, from the left and the right
    assert not torch.allclose(toward(math.pi), toward(0.0))
    torch.testing.assert_close(GoalExtractor(distance_scale=30.0)(torch.tensor([[15.0, math.pi / 2]])),
                               torch.tensor([[0.5, 1.0, 0.0]]))


def test_dueling_with_hand_set_heads():
    # Zero the last layers' weights: V and A are then their biases, whatever the input.
    actions, quantiles = 3, 4
    net = QNetwork(extractors("lidar"), actions=actions, quantiles=quantiles, dueling=True, hidden=256)
    value_bias = torch.tensor([-2.0, -1.0, 1.0, 2.0])  # a spread distribution, the same for all actions
    advantage_bias = torch.tensor([[1.0, 2.0, 3.0, 4.0], [0.0, 0.0, 0.0, 0.0], [5.0, -1.0, 0.0, 2.0]])
    with torch.no_grad():
        net.value_head[2].weight.zero_()
        net.value_head[2].bias.copy_(value_bias)
        net.advantage_head[2].weight.zero_()
        net.advantage_head[2].bias.copy_(advantage_bias.reshape(-1))
    observation = batch(2)
    z = run(net, observation)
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
    torch.testing.assert_close(run(net, observation), value_bias.expand(2, actions, quantiles))


def test_dueling_identity_with_trained_like_weights():
    # With arbitrary weights the action mean of Z is exactly the value stream, per quantile.
    torch.manual_seed(1)
    net = network(quantiles=5)
    captured = {}
    net.value_head.register_forward_hook(lambda module, inputs, output: captured.update(v=output))
    z = run(net, batch(4))
    torch.testing.assert_close(z.mean(1), captured["v"])


@pytest.mark.parametrize(("observation", "algo"), [("camera+lidar", "qr-d3qn"), ("lidar", "dqn")])
def test_every_parameter_gets_a_gradient(observation, algo):
    torch.manual_seed(0)
    net = network(observation, algo=algo)
    z = run(net, batch(4))
    # A random projection: sum(Z) would cancel the centred advantages.
    (z * torch.randn_like(z)).sum().backward()
    for name, parameter in net.named_parameters():
        assert parameter.grad is not None and parameter.grad.abs().sum() > 0, name


def test_same_seed_same_network():
    def build(seed):
        torch.manual_seed(seed)
        return network()

    first, second, other = build(7), build(7), build(8)
    for (name, a), (_, b) in zip(first.state_dict().items(), second.state_dict().items()):
        assert torch.equal(a, b), name
    inputs = batch(2)
    assert torch.equal(run(first, inputs), run(second, inputs))
    assert not torch.equal(run(first, inputs), run(other, inputs))


def test_parameter_count_of_the_paper_net():
    net = network()
    conv = (4 * 32 * 64 + 32) + (32 * 64 * 16 + 64) + (64 * 64 * 9 + 64)
    lstm = 4 * 64 * (10 + 64) + 2 * 4 * 64
    features = 2304 + 64 + 3
    value = (features * 256 + 256) + (256 * 30 + 30)
    advantage = (features * 256 + 256) + (256 * 330 + 330)
    assert parameter_count(net) == conv + lstm + value + advantage == 1_404_424


def test_real_env_observation(paper_env):
    obs, _ = paper_env.reset(seed=0)
    net = build_network(AgentConfig(), paper_env.config)
    tensors = {key: torch.from_numpy(np.asarray(value))[None] for key, value in obs.items()}
    z = run(net, tensors)
    assert z.shape == (1, paper_env.action_space.n, 30)
    assert torch.isfinite(z).all()


def test_the_output_is_the_same_with_and_without_gradients():
    # The camera input takes another memory layout without gradients (see CameraExtractor.forward):
    # acting and the target pass see the numbers the gradient pass sees, to the bit where oneDNN runs its
    # AVX-512 convolutions, and within float32 rounding where it runs the AVX2 ones.
    torch.manual_seed(0)
    net = network()
    observation = {"image": torch.randint(0, 256, (8, 4, 80, 80), dtype=torch.uint8),
                   "scan": torch.rand(8, 180) * 10, "goal": torch.rand(8, 2)}
    with torch.no_grad():
        without = run(net, observation)
    with_gradients = run(net, observation).detach()
    assert torch.allclose(without, with_gradients, rtol=1e-5, atol=1e-6)
    if "avx512f" in kernels.cpu()["flags"] and not os.environ.get("ONEDNN_MAX_CPU_ISA"):
        assert torch.equal(without, with_gradients)
