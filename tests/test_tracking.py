"""`viac-bench run --track tensorboard|wandb`: what a real run logged, read back from TensorBoard's event
files and W&B's offline run directory, against what the store holds; a missing package is one line."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest
from conftest import REPO, cli
from run_helpers import PENDULUM, needs_ray, setup_extras, specs

from viac_bench.cli import main as cli_module
from viac_bench.results.store import Store
from viac_bench.run import tracking
from viac_bench.run.events import EvalRecord, Evaluated, Finished, Started

pytest.importorskip("tensorboard", reason="--track tensorboard is the viac-bench[tensorboard] extra")

TINY = [
    *("run", "--suite", "classic", "--tasks", "Pendulum", "--agents", "td3", "--seeds", "1"),
    *("--steps", "300", "--learning-starts", "100", "--eval-every", "150", "--eval-episodes", "1"),
    *("--workers", "1", "--torch-threads", "1", "--no-probe"),
]


def test_setup_and_ci_install_the_tracking_extras() -> None:
    """CI's scripts/setup.sh installs both extras, so the tests here run there instead of being skipped;
    neither is a requirement of viac-bench itself."""
    import tomllib

    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    assert {"tensorboard", "wandb"} <= setup_extras()
    assert project["optional-dependencies"]["tensorboard"] == ["tensorboard>=2.16"]
    assert not any(d.startswith(("tensorboard", "wandb")) for d in project["dependencies"])


def _accumulator(folder: Path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(folder), size_guidance={"scalars": 0, "tensors": 0})
    acc.Reload()
    return acc


def _scalars(acc, tag: str) -> list[tuple[int, float]]:
    return [(e.step, e.value) for e in acc.Scalars(tag)]


def _same(series: list[tuple[int, float]], expected: list[tuple[int, float]]) -> bool:
    """The same steps, and the same values up to float32 (TensorBoard stores scalars as float32)."""
    steps, values = zip(*series, strict=True) if series else ((), ())
    want_steps, want = zip(*expected, strict=True) if expected else ((), ())
    return steps == want_steps and list(values) == pytest.approx(list(want), rel=1e-6)


@pytest.mark.slow
def test_a_real_run_logs_to_tensorboard_and_wandb_what_the_store_holds(tmp_path: Path) -> None:
    """Two seeds trained batched: two runs open at once in the driver, one W&B group."""
    pytest.importorskip("wandb", reason="--track wandb is the viac-bench[wandb] extra")
    store = tmp_path / "r.db"
    env = {**os.environ, "WANDB_MODE": "offline"}
    tracks = ["--track", "tensorboard", "--track", "wandb"]
    args = [
        *TINY,
        "--seeds",
        "2",
        "--vectorize-seeds",
        "2",
        "--store",
        str(store),
        *tracks,
    ]  # the last --seeds
    proc = cli(*args, env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    with Store(store) as s:
        runs = sorted(s.runs(), key=lambda r: r.seed)
        evals = {r.seed: s.evaluations(r.key) for r in runs}
        train = {r.seed: s.train_metrics(r.key) for r in runs}
    assert [r.seed for r in runs] == [0, 1] and [e["step"] for e in evals[1]] == [150, 300]
    offline = {}
    for path in (tmp_path / "wandb").glob("offline-run-*"):
        records = wandb_records(next(path.glob("run-*.wandb")))
        (meta,) = [r.run for r in records if r.WhichOneof("record_type") == "run"]
        offline[meta.display_name] = records
    assert sorted(offline) == ["classic/Pendulum-v1/td3/seed-0", "classic/Pendulum-v1/td3/seed-1"]

    for run in runs:
        returns = [(e["step"], sum(e["returns"]) / len(e["returns"])) for e in evals[run.seed]]
        # TensorBoard: a run folder named task/label/seed, scalars by env step equal to the store's.
        acc = _accumulator(tmp_path / "tensorboard" / "classic" / "Pendulum-v1" / "td3" / f"seed-{run.seed}")
        assert _same(_scalars(acc, "eval/mean_reward"), returns)
        assert _same(_scalars(acc, "viac/eval/q_bias"), [(e["step"], e["q_bias"]) for e in evals[run.seed]])
        assert [s for s, _ in _scalars(acc, "viac/eval/updates")] == [150, 300]
        assert [v for _, v in _scalars(acc, "viac/eval/updates")] == [e["updates"] for e in evals[run.seed]]
        assert _scalars(acc, "viac/eval/wall_s")[-1][1] > 0
        # Every 100 updates (the default --track-every), each seed's own: updates 100 and 200.
        assert _scalars(acc, "train/n_updates") == [(200, 100.0), (300, 200.0)]
        (last_step, last) = train[run.seed][-1]
        critic = _scalars(acc, "train/critic_loss")
        assert last_step == 300 and sum(v for _, v in critic) / 2 == pytest.approx(
            last["critic_loss"], rel=1e-5
        )
        # The resolved config as TensorBoard hyperparameters (the HParams dashboard's session).
        from tensorboard.plugins.hparams import plugin_data_pb2

        content = acc.PluginTagToContent("hparams")["_hparams_/session_start_info"]
        hparams = plugin_data_pb2.HParamsPluginData.FromString(content).session_start_info.hparams
        assert hparams["task"].string_value == "classic/Pendulum-v1"
        assert hparams["seed"].number_value == run.seed and hparams["key"].string_value == run.key
        assert hparams["budget.steps"].number_value == 300
        assert hparams["config.algorithm_config.lr"].number_value == pytest.approx(3e-4)
        # W&B: an offline run under the store's folder, named and grouped, its config and history logged.
        check_wandb_offline_run(offline[f"classic/Pendulum-v1/td3/seed-{run.seed}"], run, returns)


@pytest.mark.slow
@needs_ray
def test_on_ray_the_driver_logs_what_the_workers_send(tmp_path: Path) -> None:
    """The workers are Ray tasks; the driver alone writes the event files, from the records it stores."""
    store = tmp_path / "r.db"
    proc = cli(*TINY, "--store", str(store), "--executor", "ray", "--track", "tensorboard")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    with Store(store) as s:
        evals = s.evaluations()
    returns = [(e["step"], sum(e["returns"]) / len(e["returns"])) for e in evals]
    acc = _accumulator(tmp_path / "tensorboard" / "classic" / "Pendulum-v1" / "td3" / "seed-0")
    assert [step for step, _ in returns] == [150, 300] and _same(_scalars(acc, "eval/mean_reward"), returns)
    # the training metrics between evaluations come from the Ray workers too
    assert [step for step, _ in _scalars(acc, "train/n_updates")] == [200, 300]


#: The tags SB3's TD3 logs (its logger and EvalCallback) that a TD3 run here logs too.
SB3_TAGS = {
    "train/actor_loss",
    "train/critic_loss",
    "train/n_updates",
    "rollout/ep_rew_mean",
    "rollout/ep_len_mean",
    "time/fps",
    "time/episodes",
    "time/time_elapsed",
    "time/total_timesteps",
    "eval/mean_reward",
    "eval/mean_ep_length",
}


@pytest.mark.slow
def test_training_metrics_reach_tensorboard_every_track_every_updates_under_sb3_tags(tmp_path: Path) -> None:
    """300 env steps, updates from step 100 on: --track-every 50 gives points at updates 50, 100, 150, 200
    (env steps 150 to 300) that the store never holds (it keeps one training record, at 300); their
    critic losses average to the store's, over the same 200 updates."""
    store = tmp_path / "r.db"
    proc = cli(*TINY, "--store", str(store), "--track", "tensorboard", "--track-every", "50")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    with Store(store) as s:
        (run,) = s.runs()
        evals, train = s.evaluations(run.key), s.train_metrics(run.key)
    acc = _accumulator(tmp_path / "tensorboard" / "classic" / "Pendulum-v1" / "td3" / "seed-0")
    tags = set(acc.Tags()["scalars"])
    assert tags >= SB3_TAGS and "viac/train/q_mean" in tags and "viac/eval/q_bias" in tags
    assert all(t in SB3_TAGS or t.startswith("viac/") for t in tags), sorted(tags - SB3_TAGS)
    every = [150, 200, 250, 300]
    for tag in ("train/critic_loss", "train/actor_loss", "time/fps", "time/episodes", "time/total_timesteps"):
        assert [step for step, _ in _scalars(acc, tag)] == every, tag
    assert [v for _, v in _scalars(acc, "train/n_updates")] == [50, 100, 150, 200]
    assert [v for _, v in _scalars(acc, "time/total_timesteps")] == every
    assert [step for step, _ in train] == [300]  # the store's own pace (every 1000 env steps, and the end)
    (_, stored) = train[0]
    critic = [v for _, v in _scalars(acc, "train/critic_loss")]
    assert sum(critic) / len(critic) == pytest.approx(stored["critic_loss"], rel=1e-5)
    # Pendulum's episodes are 200 steps: the first ends at step 200, and it is the only one by step 300.
    assert _scalars(acc, "rollout/ep_len_mean") == [(200, 200.0), (250, 200.0), (300, 200.0)]
    assert _same(_scalars(acc, "rollout/ep_rew_mean")[-1:], [(300, stored["train_return"])])
    returns = [(e["step"], sum(e["returns"]) / len(e["returns"])) for e in evals]
    assert _same(_scalars(acc, "eval/mean_reward"), returns) and [s for s, _ in returns] == [150, 300]
    assert [v for _, v in _scalars(acc, "eval/mean_ep_length")] == [200.0, 200.0]
    # The resolved config through the HParams plugin: the experiment (its hyperparameters and metrics) and
    # this run's session.
    from tensorboard.plugins.hparams import plugin_data_pb2

    content = acc.PluginTagToContent("hparams")
    experiment = plugin_data_pb2.HParamsPluginData.FromString(content["_hparams_/experiment"]).experiment
    assert {m.name.tag for m in experiment.metric_infos} == {"eval/mean_reward", "viac/eval/q_bias"}
    assert "config.algorithm_config.policy_delay" in {h.name for h in experiment.hparam_infos}
    session = plugin_data_pb2.HParamsPluginData.FromString(content["_hparams_/session_start_info"])
    hparams = session.session_start_info.hparams
    assert hparams["key"].string_value == run.key and hparams["budget.eval_every"].number_value == 150
    # --track-every is not part of a run's identity: another value plans the same, completed, run.
    again = cli(*TINY, "--store", str(store), "--track", "tensorboard", "--track-every", "7", "--dry-run")
    assert again.returncode == 0 and "1 already complete" in again.stdout, again.stdout + again.stderr


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("0", "--track-every must be > 0, got 0"),
        ("-5", "--track-every must be > 0, got -5"),
        ("x", "argument --track-every: invalid int value: 'x'"),
    ],
)
def test_a_bad_track_every_is_one_line_exit_2_before_anything_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], value: str, message: str
) -> None:
    store = tmp_path / "r.db"
    argv = [*TINY, "--store", str(store), "--track", "tensorboard", f"--track-every={value}"]
    try:
        code = cli_module.main(argv)
    except SystemExit as exc:  # argparse's own refusal of a non-integer
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and message in err, err
    assert not store.exists()


def test_an_experiment_file_sets_track_every(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The file key is the flag's, checked alike (the flag would have told the same)."""
    config = tmp_path / "board.toml"
    config.write_text('suite = "classic"\ntrack = ["tensorboard"]\ntrack-every = 0\n')
    assert cli_module.main(["run", "--config", str(config), "--store", str(tmp_path / "r.db")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "track-every" in err and "must be > 0, got 0" in err, err


def wandb_records(path: Path) -> list:
    """The records of a W&B offline run file (`run-ID.wandb`), as `wandb sync` reads them: after a 7-byte
    header (`:W&B`, magic, version), LevelDB-log blocks of 32 KiB holding chunks (CRC, length, type: 1 a whole
    record, 2-4 its first, middle and last parts) of `wandb.proto` Record messages."""
    from wandb.proto import wandb_internal_pb2

    data = path.read_bytes()
    assert data[:4] == b":W&B"
    block, pos, parts, records = 32768, 7, b"", []
    while pos + 7 <= len(data):
        if block - pos % block < 7:  # a block's tail too short for a chunk header is padding
            pos += block - pos % block
            continue
        length, kind = int.from_bytes(data[pos + 4 : pos + 6], "little"), data[pos + 6]
        parts += data[pos + 7 : pos + 7 + length]
        pos += 7 + length
        if kind in (1, 4):
            record = wandb_internal_pb2.Record()
            record.ParseFromString(parts)
            records.append(record)
            parts = b""
    return records


def check_wandb_offline_run(records: list, run, returns: list[tuple[int, float]]) -> None:
    (meta,) = [r.run for r in records if r.WhichOneof("record_type") == "run"]
    assert meta.run_group == "classic/Pendulum-v1/td3" and meta.project == "viac-bench"
    config = {u.key: json.loads(u.value_json) for u in meta.config.update}
    assert config["task"] == "classic/Pendulum-v1" and config["key"] == run.key and config["seed"] == run.seed
    assert config["budget"]["steps"] == 300
    assert config["config"]["algorithm_config"]["lr"] == pytest.approx(3e-4)
    assert config["provenance"]["seeds_batched"] == 2
    history = [
        {i.key or "/".join(i.nested_key): json.loads(i.value_json) for i in r.history.item}
        for r in records
        if r.WhichOneof("record_type") == "history"
    ]
    logged = [(h["_step"], h["eval/mean_reward"]) for h in history if "eval/mean_reward" in h]
    assert _same(logged, returns)
    assert [h["_step"] for h in history if "train/critic_loss" in h] == [200, 300]
    assert history[-1]["time/fps"] > 0 and history[-1]["train/n_updates"] == 200
    (exit_,) = [r.exit for r in records if r.WhichOneof("record_type") == "exit"]
    assert exit_.exit_code == 0


def _evaluated(key: str, step: int, value: float) -> Evaluated:
    return Evaluated(key, EvalRecord(step, step, [value], [200], None, 0.5, 1.0), 1.0)


def test_a_resumed_run_replaces_what_its_killed_attempt_logged_after_the_checkpoint(tmp_path: Path) -> None:
    """As the store does: a run resumed from its checkpoint at step 150 keeps what was logged up to 150 and
    replaces the rest, whatever its killed attempt had written past it."""
    (spec,) = specs([PENDULUM])
    warnings: list[str] = []
    first = tracking.Tracking(["tensorboard"], tmp_path, warnings.append)
    first.event(spec, Started(spec.key, "node", 0, {}))
    for step, value in ((150, -1000.0), (300, -900.0)):
        first.event(spec, _evaluated(spec.key, step, value))
    first.close()  # the driver was killed here: no Finished
    second = tracking.Tracking(["tensorboard"], tmp_path, warnings.append)
    second.event(spec, Started(spec.key, "node", 150, {}))
    second.event(spec, _evaluated(spec.key, 300, -500.0))
    second.event(spec, Finished(spec.key, "completed"))
    second.close()
    acc = _accumulator(tmp_path / "tensorboard" / tracking.run_name(spec))
    assert _scalars(acc, "eval/mean_reward") == [(150, -1000.0), (300, -500.0)]
    assert all(w.startswith("tensorboard: event files in ") for w in warnings), warnings


def test_a_tracker_that_fails_is_reported_once_and_dropped(tmp_path: Path) -> None:
    (spec,) = specs([PENDULUM])
    blocked = tmp_path / "a-file"
    blocked.write_text("not a folder")
    warnings: list[str] = []
    tracker = tracking.Tracking(["tensorboard"], blocked, warnings.append)
    tracker.event(spec, Started(spec.key, "node", 0, {}))
    tracker.event(spec, _evaluated(spec.key, 150, -1000.0))
    tracker.close()
    assert len(warnings) == 1 and warnings[0].startswith("--track tensorboard stopped (")
    assert warnings[0].endswith("; the store has every result")


@pytest.mark.parametrize(("name", "module"), [("tensorboard", "tensorboard"), ("wandb", "wandb")])
def test_a_missing_tracker_package_names_its_extra_before_anything_runs(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    name: str,
    module: str,
) -> None:
    monkeypatch.setitem(sys.modules, module, None)  # what Python does for a package that is not installed
    store = tmp_path / "r.db"
    assert cli_module.main([*TINY, "--store", str(store), "--track", name]) == 2
    err = capsys.readouterr().err
    install = f"pip install 'viac-bench[{name}]'"
    assert err == f"viac-bench: error: --track {name} needs {module}, which is not installed: {install}\n"
    assert not store.exists()
