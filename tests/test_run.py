"""One experiment end to end with the smoke preset: files, learning, determinism, bad input."""
import json
import math
import shutil

import numpy as np
import pandas as pd
import pytest
import torch

from ablations.__main__ import main as ablations_main
from uniuncer_mini.experiment import run, train
from uniuncer_mini.experiment.runconfig import RunConfig
from uniuncer_mini.models import losses
from uniuncer_mini.models.interface import predict_plans
from uniuncer_mini.models.losses import NonFiniteLoss
from uniuncer_mini.world.config import ConfigError, WorldConfig

PLANNING = [f"{m}_{h}{s}" for m in ("l2", "col") for h in ("1s", "2s", "3s", "avg") for s in ("", "_step")]
UNCERTAINTY = [f"{br}_{k}" for br in ("map", "agent") for k in ("nll", "crps", "cov50", "cov90", "miscal", "spearman",
                                                                  "recal_factor", "cov50_recal", "cov90_recal",
                                                                  "recal_both_factor", "cov50_recal_both", "cov90_recal_both")]
TIMINGS = ("data_s", "train_s", "eval_s", "total_s", "fps")
FULL_RUN = pytest.mark.xdist_group("full_run")


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):  # its tests are one xdist group (FULL_RUN), so it trains in one process only
    out = tmp_path_factory.mktemp("runs") / "full"
    cfg = RunConfig(preset="smoke", s_uncer=True, d_uncer=True, uncer_gate=True, epochs=4, out=str(out))
    return cfg, run.run_experiment(cfg, progress=False), out


@FULL_RUN
def test_full_run_writes_a_complete_folder(full_run):
    cfg, metrics, out = full_run
    assert {p.name for p in out.iterdir()} >= {"config.json", "metrics.json", "log.csv", "last.pt", "best.pt",
                                               "per_scene.npz"}
    assert RunConfig.from_dict(json.loads((out / "config.json").read_text())) == cfg
    stored = json.loads((out / "metrics.json").read_text())
    for name in PLANNING + UNCERTAINTY + ["map_precision", "agent_recall", "agent_velocity_error", "agent_heading_error",
                                          "params_m", "fps"]:
        assert name in stored and math.isfinite(stored[name]), name
    assert stored["test_scenes"] == 24
    for name in PLANNING + UNCERTAINTY:                          # and the same on the hard split
        assert math.isfinite(stored["hard_" + name]), name
    assert stored["hard_test_scenes"] == 24 and "hard_fps" not in stored


@FULL_RUN
def test_a_run_made_before_the_hard_split_is_scored_on_it_as_a_new_run_would_be(full_run, tmp_path):
    """`ablations hard-split` on a copy stripped of its hard_ metrics and arrays gives them back, equal."""
    out = full_run[2]
    sweep = tmp_path / "sweep"
    shutil.copytree(out, sweep / "runs" / "full__seed0")
    (sweep / "sweep.json").write_text(json.dumps({"preset": "smoke", "seeds": [0], "grid": {
        "name": "t", "title": "T", "rows": [{"name": "full", "label": "Full", "config": {}}]}}))
    old = sweep / "runs" / "full__seed0"
    stored = json.loads((old / "metrics.json").read_text())
    (old / "metrics.json").write_text(json.dumps({k: v for k, v in stored.items() if not k.startswith("hard_")}))
    with np.load(old / "per_scene.npz") as z:
        arrays = {k: z[k] for k in z.files}
    np.savez(old / "per_scene.npz", **{k: v for k, v in arrays.items() if not k.startswith("hard_")})
    assert ablations_main(["hard-split", str(sweep)]) == 0
    assert (sweep / "tables" / "tab4_hard.md").exists()
    rescored = json.loads((old / "metrics.json").read_text())
    for name, value in stored.items():
        if name.startswith("hard_"):
            assert rescored[name] == pytest.approx(value, nan_ok=True), name
    with np.load(old / "per_scene.npz") as z:
        np.testing.assert_array_equal(z["hard_l2"], arrays["hard_l2"])


@FULL_RUN
def test_smoke_loss_decreases_and_both_stages_are_logged(full_run):
    log = pd.read_csv(full_run[2] / "log.csv")
    assert list(log["stage"]) == [1, 1, 1, 1, 2]                # 4 joint epochs, then the planner alone
    joint = log[log["stage"] == 1]
    assert joint["loss"].iloc[-1] < joint["loss"].iloc[0]
    for term in ("map_reg", "plan_reg"):                         # the largest perception and planning terms
        assert joint[term].iloc[-1] < 0.8 * joint[term].iloc[0], term
    assert log.loc[log["stage"] == 2, "map_reg"].isna().all()   # the planner stage has planning terms only
    assert log.loc[log["stage"] == 2, "plan_reg"].notna().all()


class Interrupted(Exception):
    """Stands for a run stopped from outside (a killed worker, the end of a session)."""


def _same_weights(a, b) -> bool:
    a, b = (torch.load(path, weights_only=True)["model"] for path in (a, b))
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@FULL_RUN
def test_an_interrupted_run_started_again_trains_as_if_never_stopped_and_is_scored_at_its_last_epoch(
        full_run, tmp_path, monkeypatch, capsys):
    """full_run's config with checkpoint "last", stopped within the joint stage (epoch 2), then at
    its end before the planner stage (epoch 4), each time started again. Training is deterministic
    and the interruptions change nothing (checkpoint selection neither): log, last and best
    weights equal full_run's, bit for bit. Its plans are those of full_run's last.pt, and
    load_model reloads the weights the run was scored with."""
    cfg, _, whole = full_run
    cut_dir = tmp_path / "cut"
    cut = RunConfig(**{**cfg.to_dict(), "checkpoint": "last", "out": str(cut_dir)})
    real_atomic_write, resumed = train.atomic_write, "resuming the training after epoch"
    for stop_after in (2, 4):
        def atomic_write_then_stop(path, write, suffix=".tmp"):
            real_atomic_write(path, write, suffix)
            if path.name == train.RESUME and torch.load(path, weights_only=True)["epoch"] == stop_after:
                raise Interrupted
        monkeypatch.setattr(train, "atomic_write", atomic_write_then_stop)
        with pytest.raises(Interrupted):
            run.run_experiment(cut, progress=False)
        monkeypatch.undo()
        assert not (cut_dir / "metrics.json").exists()
        assert (resumed in capsys.readouterr().out) == (stop_after == 4)
    assert run.resume_state(cut_dir, run.resume_tag(RunConfig(**{**cut.to_dict(), "seed": 1}))) is None

    run.run_experiment(cut, progress=False)
    assert f"{resumed} 4 of 5" in capsys.readouterr().out
    assert not (cut_dir / train.RESUME).exists()  # a finished run leaves none
    logs = [pd.read_csv(folder / "log.csv").drop(columns="seconds") for folder in (whole, cut_dir)]
    pd.testing.assert_frame_equal(*logs)
    assert _same_weights(whole / "last.pt", cut_dir / "last.pt") and _same_weights(whole / "best.pt", cut_dir / "best.pt")
    test = run.test_split(cfg, progress=False)
    with np.load(cut_dir / "per_scene.npz") as z:
        scored = z["plan"]
    np.testing.assert_allclose(predict_plans(run.load_model(whole, "last.pt")[1], test), scored, atol=1e-5)
    np.testing.assert_allclose(predict_plans(run.load_model(cut_dir)[1], test), scored, atol=1e-5)


@pytest.mark.parametrize("planner", ["constant_velocity", "ego_mlp"])
def test_reference_planners(planner, tmp_path):
    m = run.run_experiment(RunConfig(preset="smoke", planner=planner, out=str(tmp_path / planner)), progress=False)
    assert m["l2_avg"] > 0 and (tmp_path / planner / "metrics.json").exists()


@pytest.mark.parametrize("options", [{}, {"d_uncer": True, "uncer_gate": True, "gate_target": "ego",
                                          "diffusion_status": "history"}, {"perception": "sensor", "d_uncer": True}])
def test_a_diffusiondrive_run_reloads_to_the_same_plans(options, tmp_path):
    cfg = RunConfig(preset="smoke", planner="diffusiondrive", out=str(tmp_path / "dd"), **options)
    m = run.run_experiment(cfg, progress=False)
    assert m["l2_avg"] > 0
    _, model = run.load_model(tmp_path / "dd")
    with np.load(tmp_path / "dd" / "per_scene.npz") as z:
        np.testing.assert_allclose(predict_plans(model, run.test_split(cfg, progress=False)), z["plan"], atol=1e-5)


def test_a_run_whose_planner_reads_the_decoded_elements_only(tmp_path):
    cfg = RunConfig(preset="smoke", planner_reads="decoded", s_uncer=True, out=str(tmp_path / "decoded"))
    m = run.run_experiment(cfg, progress=False)
    assert m["l2_avg"] > 0 and json.loads((tmp_path / "decoded" / "config.json").read_text())["planner_reads"] == "decoded"


def test_a_run_with_a_planner_ensemble_reloads_to_the_same_plans(tmp_path):
    cfg = RunConfig(preset="smoke", s_uncer=True, d_uncer=True, uncer_gate=True, planner_ensemble=2,
                    out=str(tmp_path / "ensemble"))
    m = run.run_experiment(cfg, progress=False)
    assert m["l2_avg"] > 0
    _, model = run.load_model(tmp_path / "ensemble")
    assert len(model.planner.members) == 2
    with np.load(tmp_path / "ensemble" / "per_scene.npz") as z:
        np.testing.assert_allclose(predict_plans(model, run.test_split(cfg, progress=False)), z["plan"], atol=1e-5)


@pytest.mark.parametrize("values, field", [
    ({"s_uncer": "true"}, "s_uncer"),
    ({"seed": 1.5}, "seed"),
    ({"checkpoint": "final"}, "checkpoint"),
    ({"b_jitter": -0.1, "perception": "sensor", "token_scale": True}, "b_jitter"),
    ({"b_jitter": 0.3, "perception": "sensor"}, "b_jitter"),
    ({"b_lr_scale": 0.0, "perception": "sensor", "d_uncer": True}, "b_lr_scale"),
    ({"b_lr_scale": 0.1}, "b_lr_scale"),
    ({"epochs": 0}, "epochs"),
    ({"preset": "huge"}, "preset"),
    ({"gate_target": "space"}, "gate_target"),
    ({"device": "cuda"}, "device"),
    ({"lr": 5.0}, "lr"),
    ({"uncertainty_source": "oracle"}, "uncertainty_source"),
    ({"planner": "ego_mlp", "d_uncer": True}, "planner"),
    ({"world": {"noise_base": -1}}, "world"),
    ({"planner_reads": "decoded", "perception": "sensor"}, "planner_reads"),
    ({"planner_reads": "decoded", "uncer_gate": True}, "gate_target"),
    ({"planner_reads": "decoded_temporal", "perception": "ground_truth"}, "planner_reads"),
    ({"fusion_mode": "sum"}, "fusion_mode"),
    ({"fusion_residual": "skip"}, "fusion_residual"),
    ({"uncertainty_source": "constant", "s_uncer": True}, "uncertainty_source"),
    ({"uncertainty_source": "constant", "perception": "sensor"}, "uncertainty_source"),
    ({"token_scale": True}, "token_scale"),
    ({"fusion_delay": 2, "perception": "sensor", "d_uncer": True}, "fusion_delay"),
    ({"fusion_delay": 9, "perception": "sensor", "d_uncer": True, "fusion_residual": "zero_init", "planner_epochs": 9}, "fusion_delay"),
    ({"fusion_delay": -1}, "fusion_delay"),
    ({"plan_clearance": -1.0}, "plan_clearance"),
    ({"planner": "ego_mlp", "plan_clearance": 1.0}, "plan_clearance"),
    ({"mode_score": "nearest"}, "mode_score"),
    ({"planner": "constant_velocity", "mode_score": "safe_plan"}, "mode_score"),
    ({"fresh_noise": True}, "fresh_noise"),
    ({"fresh_noise": True, "perception": "sensor", "world": {"noise_correlation": 0.5}}, "fresh_noise"),
    ({"token_scale": True, "perception": "ground_truth"}, "token_scale"),
    ({"planner_ensemble": 0}, "planner_ensemble"),
    ({"train_scenes": 5}, "train_scenes"),                              # fewer than the 6 anchors
    ({"planner": "diffusiondrive", "train_scenes": 19}, "train_scenes"),  # fewer than its 20
    ({"planner": "ego_mlp", "planner_ensemble": 2}, "planner_ensemble"),
    ({"planner": "diffusiondrive", "s_uncer": True}, "s_uncer"),
    ({"planner": "diffusiondrive", "uncer_gate": True, "gate_target": "ego"}, "gate_target"),
    ({"diffusion_status": "history"}, "diffusion_status"),
    ({"hard_train_share": 1.0}, "hard_train_share"),
    ({"hard_train_share": -0.1}, "hard_train_share"),
    ({"hard_train_share": 0.5, "benchmark": "navhard"}, "hard_train_share"),
    ({"hard_train_extra": -1}, "hard_train_extra"),
    ({"hard_train_extra": 8, "benchmark": "navhard"}, "hard_train_extra"),
    ({"b_target": "noise"}, "b_target"),
    ({"b_target": "sensor"}, "b_target"),                               # no Laplace head
    ({"b_target": "sensor", "perception": "sensor", "s_uncer": True}, "b_target"),
    ({"shift_augment": 9}, "shift_augment"),
    ({"shift_augment": 2, "perception": "sensor"}, "shift_augment"),
    ({"shift_augment": 1, "planner": "ego_mlp"}, "shift_augment"),
    ({"colour": "red"}, "colour"),
    ({"world": {"resolution": 0.96}}, "world"),                         # 50 pixels: not a multiple of 4
    ({"planner": "diffusiondrive", "world": {"bev_x": [-12.0, 48.0]}}, "world"),
])
def test_bad_config_names_the_field(values, field, tmp_path):
    import torch
    if field == "device" and torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    with pytest.raises(ConfigError, match=field):
        RunConfig.from_dict({**values, "out": str(tmp_path / "never")})
    assert not (tmp_path / "never").exists()


def test_the_raster_the_learned_perception_is_built_for_is_the_worlds_default():
    """The model's BEV constants are WorldConfig's defaults; the learned perception takes another
    resolution (the model gets it) but not another BEV; the instruments take any BEV."""
    from uniuncer_mini.models.evidence import RASTER_BEV_X, RASTER_BEV_Y, RASTER_RESOLUTION
    world = WorldConfig()
    assert (tuple(world.bev_x), tuple(world.bev_y), world.resolution) == (RASTER_BEV_X, RASTER_BEV_Y, RASTER_RESOLUTION)
    assert world.grid_shape == (64, 64) and RunConfig().model_config().resolution == RASTER_RESOLUTION
    assert RunConfig(world={"resolution": 0.5}).model_config().resolution == 0.5
    for values in ({"perception": "sensor"}, {"perception": "ground_truth"}, {"planner": "constant_velocity"},
                   {"planner": "ego_mlp"}, {"planner": "diffusiondrive", "perception": "sensor"}):
        RunConfig.from_dict({**values, "world": {"resolution": 0.96, "bev_x": [-12.0, 36.0 + 0.96]}})


def test_hard_train_share_puts_stage2_scenes_of_their_own_stream_in_the_first_stage():
    """A quarter of the 48 smoke scenes: the first 36 of the stage1 stream, then the first 12 of
    stage2's stream data_seed + 4 (not the hard test split's); the planner stage keeps stage1."""
    from uniuncer_mini.world.dataset import dataset
    cfg = RunConfig(preset="smoke", hard_train_share=0.25)
    world = cfg.world_config()
    data, plain = run.datasets(cfg, progress=False), run.datasets(RunConfig(preset="smoke"), progress=False)
    stage2 = dataset(world, 12, cfg.data_seed + 4, "stage2", progress=False)
    for name, arr in data["train"].items():
        assert len(arr) == 48, name
        np.testing.assert_array_equal(arr[:36], plain["train"][name][:36])
        np.testing.assert_array_equal(arr[36:], stage2[name])
    for split in ("planner", "val", "test", "hard"):
        np.testing.assert_array_equal(data[split]["raster"], plain[split]["raster"])
    assert not any(np.array_equal(h, s) for h in data["hard"]["raster"] for s in stage2["raster"])


def test_hard_train_extra_adds_stage2_scenes_on_top_of_the_first_stage():
    """With a quarter replaced and 8 added: the first 36 stage1 scenes, then the first 12 + 8 of
    the stage2 stream data_seed + 4 (the share's scenes first); alone, 8 added to all 48 stage1."""
    from uniuncer_mini.world.dataset import dataset
    cfg = RunConfig(preset="smoke")
    plain = run.datasets(cfg, progress=False)
    stage2 = dataset(cfg.world_config(), 20, cfg.data_seed + 4, "stage2", progress=False)
    for fields, n_easy, n_hard in (({"hard_train_share": 0.25, "hard_train_extra": 8}, 36, 20), ({"hard_train_extra": 8}, 48, 8)):
        data = run.datasets(RunConfig(preset="smoke", **fields), progress=False)
        for name, arr in data["train"].items():
            assert len(arr) == n_easy + n_hard, name
            np.testing.assert_array_equal(arr[:n_easy], plain["train"][name][:n_easy])
            np.testing.assert_array_equal(arr[n_easy:], stage2[name][:n_hard])
        np.testing.assert_array_equal(data["planner"]["raster"], plain["planner"]["raster"])


def test_cli_bad_arguments_exit_2_and_write_nothing(tmp_path, capsys):
    out = tmp_path / "never"
    for argv in (["--preset", "huge"], ["--seed", "one"], ["--epochs", "0"], ["--gate-target", "x"]):
        with pytest.raises(SystemExit) as exit_:
            run.main(argv + ["--out", str(out)])
        assert exit_.value.code == 2
    assert "epochs" in capsys.readouterr().err
    assert not out.exists()


def test_cli_runs(tmp_path, capsys):
    assert run.main(["--preset", "smoke", "--planner", "constant_velocity", "--out", str(tmp_path / "cv"),
                     "--quiet"]) == 0
    assert "l2_avg" in capsys.readouterr().out


def test_non_finite_loss_stops_and_writes_no_metrics(tmp_path, monkeypatch):
    monkeypatch.setitem(losses.WEIGHTS, "plan_cls", float("nan"))
    out = tmp_path / "nan"
    with pytest.raises(NonFiniteLoss, match=r"step 1: loss term 'plan_cls'"):
        run.run_experiment(RunConfig(preset="smoke", out=str(out)), progress=False)
    assert (out / "config.json").exists() and not (out / "metrics.json").exists()


@pytest.mark.parametrize("way_in", [dict(d_uncer=True, fusion_mode="concat", fusion_residual="zero_init"),
                                    dict(token_scale=True)])
def test_the_way_in_for_b_stays_the_identity_until_its_delay_then_learns(way_in, monkeypatch):
    """fusion_delay 1 with 2 planner epochs: after the first stage and the first planner epoch the
    b pathway's parameters (the fusion module, or token_scale's ScaleInput) are still their
    initial values (the identity: a zeroed last layer, or zero weights on log b); after the second
    they have moved. The rest of the planner trains throughout."""
    from uniuncer_mini.experiment import train as train_module
    from uniuncer_mini.models.fusion import UncertaintyFusion
    from uniuncer_mini.models.planner import ScaleInput

    def b_pathway(model):
        return [p.detach().clone() for m in model.modules() if isinstance(m, (UncertaintyFusion, ScaleInput))
                for p in m.parameters()]
    snapshots, end_epoch, build_model, initial = [], train_module._end_epoch, run.build_model, {}

    def record(model, *args):
        snapshots.append((b_pathway(model), model.planner.ego_query.detach().clone()))
        return end_epoch(model, *args)

    def build_and_keep(*args, **kwargs):
        model = build_model(*args, **kwargs)
        initial.update(b=b_pathway(model), ego_query=model.planner.ego_query.detach().clone())
        return model
    monkeypatch.setattr(train_module, "_end_epoch", record)
    monkeypatch.setattr(run, "build_model", build_and_keep)
    run.run_experiment(RunConfig(preset="smoke", perception="sensor", epochs=1, planner_epochs=2, fusion_delay=1, **way_in),
                       progress=False)
    assert len(snapshots) == 3 and initial["b"]     # the first stage's epoch, then two planner epochs
    for b, ego_query in snapshots[:2]:
        assert all(torch.equal(x, y) for x, y in zip(b, initial["b"]))
        assert not torch.equal(ego_query, initial["ego_query"])
    assert not all(torch.equal(x, y) for x, y in zip(snapshots[2][0], initial["b"]))


def test_b_lr_scale_gives_the_way_in_for_b_its_own_learning_rate(monkeypatch):
    """b_lr_scale 0.1: in both stages the optimiser holds the fusion modules' parameters, and only
    them, in a second group whose learning rate is 0.1 x the rest's at every step of the one-cycle
    schedule (torch's OneCycleLR per group); at 1 there is one group, as before the option."""
    from uniuncer_mini.experiment import train as train_module
    from uniuncer_mini.models.fusion import UncertaintyFusion
    seen, end_epoch = [], train_module._end_epoch

    def record(model, log, stage, scheduler, *args):
        fusion = {id(p) for m in model.modules() if isinstance(m, UncertaintyFusion) for p in m.parameters()}
        groups = scheduler.optimizer.param_groups
        seen.append((stage, scheduler.get_last_lr(), [{id(p) for p in g["params"]} for g in groups], fusion))
        return end_epoch(model, log, stage, scheduler, *args)
    monkeypatch.setattr(train_module, "_end_epoch", record)
    for scale in (0.1, 1.0):
        seen.clear()
        run.run_experiment(RunConfig(preset="smoke", perception="sensor", d_uncer=True, epochs=1, planner_epochs=2,
                                     b_lr_scale=scale), progress=False)
        assert [s[0] for s in seen] == [1, 2, 2]
        for _, lrs, groups, fusion in seen:
            if scale == 1.0:
                assert len(lrs) == 1
                continue
            assert lrs[1] == pytest.approx(0.1 * lrs[0]) and lrs[0] > 0
            assert groups[1] == fusion and not groups[0] & fusion


def test_the_resume_tag_holds_only_the_fields_set_away_from_their_defaults(tmp_path):
    """A field added to RunConfig with a default leaves the tag of every config from before it
    as it was, so an interrupted training written before is still taken up; a field set away from
    its default still tells two experiments apart. The runner's cheap check (the tensors mapped,
    not read) finds the same state."""
    cfg = RunConfig(preset="smoke", perception="sensor", d_uncer=True, out=str(tmp_path))
    assert run.resume_tag(cfg) == {"preset": "smoke", "perception": "sensor", "d_uncer": True, "out": str(tmp_path),
                                   "dataset_format": run.DATASET_FORMAT}
    assert run.resume_tag(RunConfig(**{**cfg.to_dict(), "b_lr_scale": 0.5})) != run.resume_tag(cfg)
    weights = torch.arange(6.0)
    torch.save({"tag": run.resume_tag(cfg), "model": {"w": weights}}, tmp_path / train.RESUME)
    for mmap in (False, True):
        state = train.resume_state(tmp_path, run.resume_tag(cfg), mmap=mmap)
        assert torch.equal(state["model"]["w"], weights)
    assert train.resume_state(tmp_path, run.resume_tag(RunConfig(**{**cfg.to_dict(), "seed": 1})), mmap=True) is None
