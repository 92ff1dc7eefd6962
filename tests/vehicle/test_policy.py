"""The vision driving policy: dCBF layer correctness, gradients, training/resume, closed-loop evaluation."""

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from examples.vehicle.learn.batches import FIELDS  # noqa: E402
from examples.vehicle.learn.policy import DrivingPolicy  # noqa: E402
from examples.vehicle.learn.train import TrainConfig, load_policy, policy_loss, train_policy  # noqa: E402


def near_obstacle_inputs(B=6):
    """States 14 m behind an obstacle disk, driving at it: the obstacle row must be active."""
    states = torch.zeros(B, 1, 5, dtype=torch.float64)
    states[..., 1] = torch.linspace(-0.5, 0.5, B)[:, None]     # d
    states[..., 2] = 14.0                                       # ds (m)
    states[..., 3] = 1.2                                        # d_obs (m)
    present = torch.ones(B, 1, dtype=torch.bool)
    v = torch.full((B, 1), 6.0, dtype=torch.float64)
    delta = torch.zeros(B, 1, dtype=torch.float64)
    u_ref = torch.tensor([[[3.0, 0.0]]], dtype=torch.float64).repeat(B, 1, 1)
    return states, present, v, delta, u_ref


def test_barrier_layer_enforces_the_rows_and_differentiates_penalties():
    policy = DrivingPolicy("dcbf")
    states, present, v, delta, u_ref = near_obstacle_inputs()
    penalties = torch.full((6, 1, 2), 1.0, dtype=torch.float64, requires_grad=True)
    u, status = policy.barrier_layer(states, present, v, delta, u_ref, penalties)
    assert (status == 0).all()
    assert not torch.allclose(u, u_ref), "the obstacle row should modify the reference control"
    # rows at the solution: A u + c >= 0 for every row (to round-off)
    d, mu, ds, d_obs, kappa = states.flatten(0, 1).unbind(-1)
    x = torch.stack([torch.zeros_like(d), d, mu, v.flatten(), delta.flatten()], -1)
    theta = torch.stack([kappa, ds, d_obs + 5.0, penalties[:, 0, 0], penalties[:, 0, 1]], -1)
    rows = policy.constraints.evaluator("torch")(x, theta.detach())
    margin = torch.einsum("bij,bj->bi", rows["A"], u.flatten(0, 1).detach()) + rows["c"]
    assert margin.min() > -1e-8
    u[..., 0].sum().backward()
    assert penalties.grad.abs().sum() > 0, "penalties must receive gradient through the active obstacle row"


def test_penalties_positive_and_variants():
    torch.manual_seed(0)
    images, measured = torch.rand(2, 3, 3, 48, 96), torch.tensor([6.0, 0.0]).repeat(2, 3, 1)
    out = DrivingPolicy("none")(images, measured)
    assert torch.equal(out.u, out.u_ref) and (out.penalties > 0).all()
    assert (out.u_ref.abs() <= torch.tensor([7.0, 1.0])).all()
    with pytest.raises(ValueError, match="needs truth"):
        DrivingPolicy("dcbf_gt")(images, measured)
    with pytest.raises(ValueError, match="variant must be one of"):
        DrivingPolicy("barrier")
    with pytest.raises(ValueError, match=r"images must have shape \(B, T, 3, H, W\)"):
        DrivingPolicy("dcbf")(images[0], measured)


@pytest.mark.parametrize("speed_target", ["hold", "cruise"])
def test_a_silent_control_head_holds_the_speed_or_returns_to_cruise_speed(speed_target, tmp_path):
    policy = DrivingPolicy("none", speed_target=speed_target)
    torch.nn.init.zeros_(policy.control_head[-1].weight)
    torch.nn.init.zeros_(policy.control_head[-1].bias)
    v = torch.tensor([0.5, 3.0, 5.95, 6.0, 8.0])
    measured = torch.stack([v, torch.full_like(v, 0.1)], -1)[:, None]
    with torch.no_grad():
        out = policy.eval()(torch.rand(5, 1, 3, 48, 96), measured)
    steer = out.u_ref[:, 0, 1]
    assert torch.equal(steer, torch.zeros(5))                      # steering always an offset from the measured
    accel = out.u_ref[:, 0, 0]
    if speed_target == "hold":
        assert torch.equal(accel, torch.zeros(5))
    else:   # 0.8 (6 - v) through the bounded derivative layer 7 tanh(. / 7): hand values
        expected = 7.0 * torch.tanh(0.8 * (6.0 - v) / 7.0)
        assert torch.allclose(accel, expected, atol=1e-5)
        assert abs(float(accel[0]) - 7 * np.tanh(4.4 / 7)) < 1e-5 and abs(float(accel[2]) - 0.04) < 1e-5
        assert accel[3] == 0 and accel[4] < -1.5
    config = TrainConfig(variant="none", epochs=1, steps_per_epoch=1, batch=2, seq=4, val_fraction=0.25,
                         speed_target=speed_target)
    train_policy(fake_dataset(E=4, T=8), config, tmp_path / "p.pt", progress=False)
    assert load_policy(tmp_path / "p.pt").speed_target == speed_target
    with pytest.raises(ValueError, match="speed_target must be one of"):
        DrivingPolicy("none", speed_target="stop")


def test_checkpoints_without_a_speed_target_load_as_hold(tmp_path):
    from examples.vehicle.learn.checkpoint import read_checkpoint, write_checkpoint

    config = TrainConfig(variant="none", epochs=1, steps_per_epoch=1, batch=2, seq=4, val_fraction=0.25)
    train_policy(fake_dataset(E=4, T=8), config, tmp_path / "p.pt", progress=False)
    state = read_checkpoint(tmp_path / "p.pt")
    del state["config"]["speed_target"]            # as the checkpoints written before the option
    write_checkpoint(state, tmp_path / "old.pt")
    assert load_policy(tmp_path / "old.pt").speed_target == "hold"
    # resuming it as a "hold" run continues it; a "cruise" run may not warm-start from its weights
    old = {"speed_target": "hold", "epochs": 1}
    more = train_policy(fake_dataset(E=4, T=8), TrainConfig(**{**config.__dict__, **old, "epochs": 2}),
                        tmp_path / "old.pt", progress=False)
    assert len(more["history"]) == 2 and more["history"][0] == state["history"][0]
    with pytest.raises(ValueError, match="speed_target='hold'.*speed_target='cruise'"):
        train_policy(fake_dataset(E=4, T=8), config, tmp_path / "new.pt", progress=False, init=tmp_path / "old.pt")


def fake_dataset(E=4, T=20, H=48, W=96, seed=0):
    rng = np.random.default_rng(seed)
    data = {"image": rng.integers(0, 255, (E, T, H, W, 3), dtype=np.uint8)}
    for k in FIELDS:
        data[k] = np.zeros((E, T), dtype=np.float32)
    data["v"][:] = 6.0
    data["d"][:] = rng.uniform(-1, 1, (E, T))
    data["a"][:] = rng.uniform(-1, 1, (E, T))
    data["valid"][:] = 1.0
    return data


def test_training_checkpoints_and_resumes(tmp_path):
    data = fake_dataset()
    ckpt = tmp_path / "policy.pt"
    config = TrainConfig(variant="dcbf", epochs=2, steps_per_epoch=3, batch=4, seq=8, val_fraction=0.25)
    first = train_policy(data, config, ckpt, progress=False)
    assert ckpt.exists() and len(first["history"]) == 2
    again = train_policy(data, TrainConfig(**{**config.__dict__, "epochs": 3}), ckpt, progress=False)
    assert again["history"][:2] == first["history"] and len(again["history"]) == 3  # extended by one epoch
    resumed = train_policy(data, TrainConfig(**{**config.__dict__, "epochs": 3}), ckpt, progress=False)
    assert resumed["history"] == again["history"]  # same config, already done: nothing retrained
    fresh = train_policy(data, TrainConfig(**{**config.__dict__, "lr": 5e-4}), ckpt, progress=False)
    assert len(fresh["history"]) == 2  # another setting: starts over
    policy = load_policy(ckpt, variant="none")
    assert policy.variant == "none"
    with pytest.raises(KeyError, match="lacks fields"):
        train_policy({"image": data["image"]}, config, tmp_path / "x.pt", progress=False)


def test_pretrained_perception_initialises_and_freezes_the_encoder(tmp_path):
    from perception import LearnedEstimator

    data = fake_dataset(E=4, T=12)
    H, W = data["image"].shape[2:4]
    est = LearnedEstimator(["d", "mu"], (H, W), seed=3)
    est.fit(data["image"].reshape(-1, H, W, 3), np.zeros((4 * 12, 2)), epochs=1, batch_size=16)
    est.save(tmp_path / "estimator.pt")
    config = TrainConfig(epochs=2, steps_per_epoch=2, batch=3, seq=6, perception=str(tmp_path / "estimator.pt"),
                         input_scale=1.0, val_fraction=0.25)
    info = train_policy(data, config, tmp_path / "policy.pt", progress=False)
    assert len(info["history"]) == 2
    (tmp_path / "estimator.pt").unlink()   # resuming restores the encoder from the checkpoint, not the estimator
    more = train_policy(data, TrainConfig(**{**config.__dict__, "epochs": 3}), tmp_path / "policy.pt", progress=False)
    assert more["history"][:2] == info["history"] and len(more["history"]) == 3
    policy = load_policy(tmp_path / "policy.pt")
    trained, source = policy.trunk.state_dict(), est.network.state_dict()
    for key in ("encoder.0.weight", "encoder.1.running_mean", "project.1.weight", "pixel_mean"):
        assert torch.equal(trained[key], source[key]), key                     # copied, then kept fixed
    assert not torch.equal(trained["lstm.weight_ih_l0"], DrivingPolicy("dcbf").trunk.lstm.weight_ih_l0)
    # the cached-feature training path computes what the images path computes
    images = torch.from_numpy(data["image"][:1, :6]).permute(0, 1, 4, 2, 3).float() / 255
    measured = torch.tensor([[[6.0, 0.0]] * 6])
    direct = policy.heads(images, measured)
    cached = policy.heads(None, measured, features=policy.encode(images))
    assert torch.allclose(direct.u_ref, cached.u_ref)
    with pytest.raises(ValueError, match="input_scale=1.0"):
        DrivingPolicy("dcbf", input_scale=0.5).load_perception(est)
    with pytest.raises(ValueError, match="does not match the policy trunk"):
        DrivingPolicy("dcbf", input_scale=1.0).load_perception(LearnedEstimator(["d"], (H, W), grid=(3, 3)))


def test_loss_is_zero_for_a_perfect_prediction():
    data = fake_dataset(E=1, T=4)
    fields = {k: torch.from_numpy(v[:, :4]) for k, v in data.items() if k != "image"}
    from examples.vehicle.learn.policy import ESTIMATED, PolicyOutput

    est = torch.stack([fields[k] for k in ESTIMATED], -1)
    u = torch.stack([fields["a"], fields["omega"]], -1)
    targets = torch.stack([fields["v"] + 0.1 * fields["a"], fields["delta"] + 0.1 * fields["omega"]], -1)
    presence = torch.full_like(fields["v"], -50.0)
    out = PolicyOutput(u, u, est, presence, targets, None, None, None)
    total, parts = policy_loss(out, fields)
    assert float(total) < 1e-12 and set(parts) == {"state", "obstacle", "presence", "targets", "control"}


def test_evaluate_writes_results_and_figures(tmp_path):
    from examples.vehicle.evaluation.report import evaluate_all

    data = fake_dataset(H=80, W=200)
    for key in ("none", "dcbf"):
        train_policy(data, TrainConfig(variant=key, epochs=1, steps_per_epoch=1, batch=2, seq=4), tmp_path /
                     f"policy_{key}.pt", progress=False)
    payload = evaluate_all(tmp_path, ["no_dcbf", "dcbf", "dcbf_gt"], episodes=2, steps=6, seed=5, workers=1,
                           out=tmp_path / "eval", lane_margin=0.45)
    saved = json.loads((tmp_path / "eval" / "results.json").read_text())
    assert set(saved["variants"]) == {"no_dcbf", "dcbf", "dcbf_gt"} == set(payload["variants"])
    for name in ("clearance.png", "lane_deviation.png", "crash_vs_error.png", "trajectories.png", "penalties.png",
                 "camera_overlay.png", "vision_policy.rrd", "RESULTS.md"):
        assert (tmp_path / "eval" / name).stat().st_size > 0, name


def test_lane_margin_tightens_only_the_lane_rows_on_estimated_states():
    from examples.vehicle.evaluation.commands import ASSETS
    from examples.vehicle.evaluation.evaluate import make_controller
    from examples.vehicle.evaluation.vision import VisionController

    x = np.array([[0.0, -1.2, 0.05, 6.0, 0.01]])
    theta = np.array([[0.0, 15.0, 6.0, 1.5, 1.5]])   # kappa, disk centre (s, d), p1, p2

    def rows(controller):
        out = controller.constraints.evaluator("numpy")(x, theta)
        return dict(zip(controller.constraints.row_names, out["c"][0]))

    plain = rows(VisionController(DrivingPolicy("dcbf"), obstacle="disk"))
    tight = rows(VisionController(DrivingPolicy("dcbf"), obstacle="disk", lane_margin=0.3))
    for name in ("lane_left", "lane_right"):   # b'' + 2 b' + b: the margin enters once through b
        assert tight[name] == pytest.approx(plain[name] - 0.3, abs=1e-12)
    assert tight["obs0"] == pytest.approx(plain["obs0"], abs=1e-12)
    # the variants on true (or noisy true) states keep |d| <= 1.97 m (the expert's bound), the policy's
    # estimates get the margin
    ckpt = ASSETS / "policy_dcbf.pt"
    assert make_controller("dcbf_gt", ckpt, 0.3).lane_margin == pytest.approx(0.03, abs=1e-12)
    assert make_controller("dcbf_noisy_1", ckpt, 0.3).lane_margin == pytest.approx(0.03, abs=1e-12)
    assert make_controller("dcbf", ckpt, 0.3).lane_margin == 0.3
    with pytest.raises(ValueError, match="lane_margin"):
        VisionController(DrivingPolicy("dcbf"), lane_margin=-0.1)


def test_d_bias_by_bin_reports_a_pull_towards_the_centre():
    from types import SimpleNamespace

    from examples.vehicle.evaluation.bias import d_bias_by_bin

    truth = np.array([[[-2.0, 0, 0, 0, 0], [0.1, 0, 0, 0, 0], [2.0, 0, 0, 0, 0], [np.nan] * 5]])
    est = truth.copy()
    est[0, :, 0] = [-1.7, 0.1, 1.6, 0.0]
    bins = d_bias_by_bin(SimpleNamespace(extras={"estimates": est, "truth": truth}), bins=(-2.5, -1.8, 1.8, 2.5))
    assert [b["steps"] for b in bins] == [1, 1, 1]
    assert bins[0]["bias"] == pytest.approx(0.3) and bins[2]["bias"] == pytest.approx(-0.4)
    assert bins[1]["bias"] == pytest.approx(0.0) and bins[2]["mae"] == pytest.approx(0.4)


def test_the_estimated_states_disk_leaves_a_lane_corridor_beside_the_scenario_obstacles():
    """At the obstacle's arc length the disk (radius r, centre shifted s outwards) needs the ego's centre at
    ``d <= d_obs - (r - s)``, the tightened lane rows at ``d >= -(2 - margin)``: at a 0.45 m margin the paper's
    disk closes that corridor for the nearer obstacles, the deployed one leaves it open for all, wider than the
    cars' touching distance (their widths); at the calibrated margin for all but the nearest."""
    from examples.vehicle.constants import CAR_WIDTH, LANE_THRESHOLD
    from examples.vehicle.evaluation.commands import ASSETS
    from examples.vehicle.evaluation.evaluate import DEPLOYMENTS, VARIANT_SPECS, lane_margins_of, make_controller
    from examples.vehicle.sim.scenarios import LATERAL

    margin = lane_margins_of({"dcbf_learned": ASSETS / "policy_dcbf.pt"})["dcbf_learned"].value   # calibrated

    def corridor(deployment, d_obs, lane_margin=0.45):
        radius, shift = DEPLOYMENTS[deployment]["disk"]
        return d_obs - (radius - shift) - (-(LANE_THRESHOLD - lane_margin))

    assert VARIANT_SPECS["dcbf_learned"][4] == "estimated"
    for name in ("dcbf_learned", "dcbf_learned_filtered"):
        assert make_controller(name, ASSETS / "policy_dcbf.pt", margin).disk == (7.9, 5.4)
    assert corridor("paper", LATERAL[0]) == pytest.approx(-0.35)          # closed by 35 cm
    assert corridor("paper", 1.35) == pytest.approx(0.0, abs=1e-12)
    assert min(corridor("estimated", d) for d in np.linspace(*LATERAL, 11)) == pytest.approx(0.05)
    # at the calibrated margin the corridor is open beside every obstacle but the nearest 5 % of the range
    assert corridor("estimated", LATERAL[0] + 0.05 * (LATERAL[1] - LATERAL[0]), margin) >= 0.0
    radius, shift = DEPLOYMENTS["estimated"]["disk"]
    assert radius - shift - CAR_WIDTH == pytest.approx(0.5)               # 0.5 m beyond touching at zero heading


def test_the_cruise_gain_is_the_experts_own_speed_recovery_rate():
    """CRUISE_GAIN against a least-squares fit of the NMPC expert's acceleration labels on the first shard of the
    clean dataset (``generate --episodes 400 --steps 80 --seed 0``; the whole dataset gives 0.78)."""
    from examples.vehicle.constants import SPEED_REF
    from examples.vehicle.data.config import DatasetConfig
    from examples.vehicle.data.shard import generate_shard
    from examples.vehicle.learn.policy import CRUISE_GAIN

    _, arrays, _ = generate_shard(DatasetConfig(episodes=400, steps=80, seed=0), 0)
    valid = arrays["valid"] > 0.5
    gain, offset = np.polyfit(SPEED_REF - arrays["v"][valid], arrays["a"][valid], 1)
    assert gain == pytest.approx(CRUISE_GAIN, abs=0.05) and abs(offset) < 0.02
