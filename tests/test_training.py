"""The joint VAE and its training: shapes, determinism, capacities, and the atp-train CLI end to end."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import torch

from atp.learn.augmentation import AugmentationConfig
from atp.learn.demos import load_demonstrations
from atp.learn.model import JointVAE, ModelConfig, Normalizer
from atp.learn.pipeline import build_model, evaluate, fit
from atp.learn.training import TrainConfig, kl_continuous_per_channel, kl_discrete

from conftest import PAPER_DEMOS

SHORT = dict(epochs=4, batch_size=100)
SHORT_SAMPLES = 400


def test_architecture_is_the_papers(lwr4):
    model = build_model(lwr4, 50, np.zeros((2, 3)) + [[0, 0, 0], [1, 1, 1]], seed=0)
    enc = [m.out_features for m in model.encoder if isinstance(m, torch.nn.Linear)]
    dec = [m.out_features for m in model.decoder if isinstance(m, torch.nn.Linear)]
    assert enc == [300, 200, 2 * 5 + 4 + 3]
    assert dec == [200, 300, 350]
    assert model.decoder[0].in_features == 5 + 4 + 3          # z, c and the goal x_g
    assert all(isinstance(m, (torch.nn.Linear, torch.nn.ReLU)) for m in model.encoder)


def test_normalizer_round_trip(lwr4):
    norm = Normalizer((lwr4.lower + lwr4.upper) / 2, (lwr4.upper - lwr4.lower) / 2, [0, -0.7, 0.2], [0.1, 0.05, 0.1])
    q = torch.as_tensor(np.stack([lwr4.lower, lwr4.upper]), dtype=torch.float32)
    u = norm.joints(q)
    torch.testing.assert_close(u, torch.tensor([[-1.0] * 7, [1.0] * 7]))
    torch.testing.assert_close(norm.joints_inv(u), q)


def test_kl_terms_against_closed_forms():
    mu = torch.tensor([[0.0, 1.0], [0.0, -1.0]])
    logvar = torch.tensor([[0.0, math.log(4.0)], [0.0, math.log(4.0)]])
    kl = kl_continuous_per_channel(mu, logvar, torch.exp(0.5 * logvar))
    torch.testing.assert_close(kl, torch.tensor([0.0, 0.5 * (1 + 4 - 1 - math.log(4.0))]))
    uniform = torch.log(torch.full((3, 4), 0.25))
    assert kl_discrete(uniform).item() == pytest.approx(0.0, abs=1e-6)
    onehot = torch.log_softmax(50.0 * torch.eye(4)[:3], dim=1)   # one-hot to within e^-50
    assert kl_discrete(onehot).item() == pytest.approx(math.log(4), abs=1e-6)


def _short_fit(lwr4, seed):
    demos = load_demonstrations(PAPER_DEMOS, lwr4)
    return fit(lwr4, demos, AugmentationConfig(num_samples=SHORT_SAMPLES, seed=seed), TrainConfig(seed=seed, **SHORT))


def test_training_is_deterministic_with_a_seed(lwr4):
    a = _short_fit(lwr4, 3)
    b = _short_fit(lwr4, 3)
    c = _short_fit(lwr4, 4)
    for (ka, va), (_, vb) in zip(a.model.state_dict().items(), b.model.state_dict().items()):
        torch.testing.assert_close(va, vb, rtol=0, atol=0, msg=ka)
    assert a.history.loss == b.history.loss
    assert a.history.loss != c.history.loss


def test_training_reduces_loss_and_tracks_kl_per_channel(lwr4):
    res = _short_fit(lwr4, 0)
    assert len(res.history.kl_continuous) == SHORT["epochs"]
    assert len(res.history.kl_continuous[0]) == 5
    assert res.history.recon[-1] < res.history.recon[0]
    report = evaluate(res, lwr4, load_demonstrations(PAPER_DEMOS, lwr4))
    assert len(report["demo_codes"]) == 4 and all(0 <= c < 4 for c in report["demo_codes"])
    assert report["raw_goal_error_m"]["median"] > 0


def test_bad_train_config_is_refused():
    from atp.errors import InvalidArgumentError

    with pytest.raises(InvalidArgumentError, match="epochs"):
        TrainConfig(epochs=0)
    with pytest.raises(InvalidArgumentError, match="capacity_ramp_fraction"):
        TrainConfig(capacity_ramp_fraction=0.0)


def test_atp_train_cli_writes_versions_with_report(tmp_path):
    store = tmp_path / "store"
    cmd = [sys.executable, "-m", "atp.cli.train", PAPER_DEMOS, "--store", str(store), "--name", "t",
           "--seed", "1", "--epochs", "3", "--samples", "300"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "epoch" in out.stderr  # the progress bar
    summary = json.loads(out.stdout)
    assert summary["model"] == "t/v1"
    folder = store / "t" / "v1"
    report = json.loads((folder / "report.json").read_text())
    for key in ("demo_codes", "kl_per_channel", "informative_channels", "raw_goal_error_m"):
        assert key in report
    assert set(report["raw_goal_error_m"]) >= {"median", "max"}
    shape = report["decoded_max_step_over_z"]                   # z = 0 is among its values
    assert shape["max_rad"] >= report["decoded_max_step_rad"] and shape["z"] in (-3, -2, -1, 0, 1, 2, 3)
    for png in ("kl.png", "latent_table.png", "traversal_z0.png", "traversal_z1.png", "goal_error.png"):
        data = (folder / "report" / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 2000
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["robot"] == "lwr4" and manifest["training"]["seed"] == 1
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert json.loads(again.stdout)["model"] == "t/v2"


def test_atp_train_cli_refuses_bad_demos(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"demonstrations": [{"positions": [[0, 0]]}]}')
    out = subprocess.run([sys.executable, "-m", "atp.cli.train", str(bad), "--store", str(tmp_path / "s"),
                          "--name", "t", "--epochs", "1"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert "bad.json, demonstration 0, field 'positions'" in out.stderr
    assert not (tmp_path / "s" / "t").exists() or not any((tmp_path / "s" / "t").iterdir())


def test_motion_types_schedule_and_goal_term_train(lwr4):
    """The two optional terms run and stay deterministic; motion_types sets ln N on I(xi; c)."""
    from atp.learn.training import motion_types_overrides

    over = motion_types_overrides(2)
    assert over["capacity_discrete_mi_max_nats"] == pytest.approx(math.log(2))
    demos = load_demonstrations(PAPER_DEMOS, lwr4)
    cfg = TrainConfig(seed=2, goal_fk_std_m=0.003, goal_fk_prior=True, **over, **SHORT)
    a = fit(lwr4, demos, AugmentationConfig(num_samples=SHORT_SAMPLES, seed=2), cfg)
    b = fit(lwr4, demos, AugmentationConfig(num_samples=SHORT_SAMPLES, seed=2), cfg)
    assert a.history.loss == b.history.loss and np.isfinite(a.history.loss).all()
    from atp.errors import InvalidArgumentError

    with pytest.raises(InvalidArgumentError, match="motion_types"):
        motion_types_overrides(1)


def test_restarts_keep_the_lowest_final_loss(lwr4):
    from atp.errors import InvalidArgumentError

    demos = load_demonstrations(PAPER_DEMOS, lwr4)
    aug = AugmentationConfig(num_samples=SHORT_SAMPLES, seed=0)
    best = fit(lwr4, demos, aug, TrainConfig(seed=5, **SHORT), restarts=3)
    assert [r["seed"] for r in best.restarts] == [5, 6, 7]
    losses = [r["final_loss"] for r in best.restarts]
    assert best.training.seed == 5 + int(np.argmin(losses))
    assert best.history.loss[-1] == pytest.approx(min(losses), abs=1e-3)
    single = fit(lwr4, demos, aug, TrainConfig(seed=5 + int(np.argmin(losses)), **SHORT))
    assert single.history.loss == best.history.loss
    with pytest.raises(InvalidArgumentError, match="restarts"):
        fit(lwr4, demos, aug, TrainConfig(seed=0, **SHORT), restarts=0)


def test_largest_step_finds_a_jump_and_where_it_is():
    from atp.learn.evaluation import largest_step

    t = np.linspace(0.0, 1.0, 10)
    decodes = np.broadcast_to(0.3 * t[:, None], (2, 3, 4, 10, 7)).copy()      # smooth: 0.033 rad a step
    assert largest_step(decodes)[0] == pytest.approx(0.3 / 9)
    decodes[1, 2, 3, 8:, 0] += 2.8                                              # another IK branch at the end
    step, where = largest_step(decodes)
    assert step == pytest.approx(2.8 + 0.3 / 9) and where == (1, 2, 3, 7, 0)


def test_decode_along_channels_is_each_channel_at_each_value(lwr4):
    """The report's shape check decodes what it says: item (k, channel, value, goal) is the decode of that
    goal with code k and z zero but for that channel."""
    from atp.learn.evaluation import decode, decode_along_channels

    demos = load_demonstrations(PAPER_DEMOS, lwr4)
    fitted = fit(lwr4, demos, AugmentationConfig(num_samples=SHORT_SAMPLES, seed=0), TrainConfig(seed=0, **SHORT))
    model = fitted.model
    goals = np.array([[0.0, -0.7, 0.2], [0.05, -0.65, 0.25]])
    values = (-3.0, 0.5, 2.0)
    out = decode_along_channels(model, goals, [1, 3], values)
    zdim = model.config.latent_continuous
    assert out.shape == (2, zdim, 3, 2, 50, 7)
    for k_i, k in enumerate([1, 3]):
        for ch in (0, zdim - 1):
            z = np.zeros((len(goals), zdim))
            z[:, ch] = values[2]
            np.testing.assert_allclose(out[k_i, ch, 2], decode(model, goals, np.full(len(goals), k), z), atol=1e-6)
    assert np.abs(out[:, 0, 0] - out[:, 0, 2]).max() > 1e-4     # the values differ, so do the decodes


def test_a_jumping_decoder_is_described_and_a_smooth_one_is_not():
    from atp.learn.evaluation import DECODE_JUMP_RAD, describe_jump

    # what a --goal-fk model of the paper's demonstrations reported (seed 0): joint 1 at the last step, z1 = +3
    shape = {"max_rad": 2.9488, "c": 3, "channel": 1, "z": 3.0, "goal_m": [0.0028, -0.6492, -0.0138],
             "waypoint": 48, "joint": 0}
    names = [f"j{i}" for i in range(1, 8)]
    text = describe_jump(shape, names)
    assert "j1" in text and "2.95 rad" in text and "48 and 49" in text and "z1 = +3" in text
    assert describe_jump(dict(shape, max_rad=DECODE_JUMP_RAD * 0.5), names) is None


def test_the_step_hinge_is_zero_for_small_steps_and_grows_with_a_jump():
    from atp.learn.training import step_hinge

    half = torch.full((7,), 2.0)                          # rad per normalised unit
    smooth = torch.linspace(0, 0.5, 50)[None, :, None].repeat(1, 1, 7)     # 0.02 rad a step
    assert step_hinge(smooth, half, 0.2).item() == 0.0
    jump = smooth.clone()
    jump[0, -1, 3] += 1.5                                 # 3 rad at the last step of one joint
    assert step_hinge(jump, half, 0.2).item() == pytest.approx(((3.0 + 0.0204 - 0.2) / 0.2) ** 2, rel=1e-2)


def test_atp_train_set_reaches_training_and_augmentation_fields():
    from atp.cli.train import _settings
    from atp.errors import InvalidArgumentError

    train, aug = _settings(["recon_std=0.01", "augmentation.neighbour_fraction=0.5"])
    assert train == {"recon_std": 0.01} and aug == {"neighbour_fraction": 0.5}
    for bad in ["augmentation.seed=1", "no_such_field=1", "recon_std", "recon_std=not-json"]:
        with pytest.raises(InvalidArgumentError) as e:
            _settings([bad])
        assert e.value.field == "set"


def test_the_goal_terms_ramp_is_a_fraction_of_training():
    from atp.errors import InvalidArgumentError

    for bad in (-0.1, 1.5):
        with pytest.raises(InvalidArgumentError) as e:
            TrainConfig(goal_fk_ramp_fraction=bad)
        assert e.value.field == "goal_fk_ramp_fraction"
