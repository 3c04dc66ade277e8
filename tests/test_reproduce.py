"""``reproduce``: what is done is read off the files, an interrupted call resumes, bad input is a
named error; the device profiles of ``train``.

The fast tests replace training, evaluation, the baselines and the report by fakes that record
their calls and write the files the real steps write (``experiment.json``, a checkpoint,
``metrics.jsonl``, ``policy/``, ``eval.json``, ``baselines.json``, ``index.md``); the slow
tests run the real commands with tiny budgets.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from textile_mjx import cli, cli_options, envs, experiments, profiles, reproduce
from textile_mjx.baselines import compare
from textile_mjx.reproduce import run as reproduce_run


class Fakes:
    """Recording stand-ins of train.run, evaluate_run, compare, time_policies, build_report."""

    def __init__(self, fail_on: str | None = None):
        self.fail_on, self.calls, self.dropped = fail_on, [], []

    def train(self, exp, runs_dir, resume, run_id, progress, log):
        self.calls.append(("train", exp.name, resume))
        run_dir = Path(runs_dir) / exp.name / run_id
        if not resume and (run_dir / "experiment.json").exists():
            raise FileExistsError(run_dir)  # as train.run does
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "experiment.json").write_text(json.dumps(exp.to_dict()))
        (run_dir / "checkpoints" / "1").mkdir(parents=True, exist_ok=True)
        half = {"update": 1, "env_steps": exp.run.total_steps // 2}
        (run_dir / "metrics.jsonl").write_text(json.dumps(half) + "\n")
        if exp.name == self.fail_on:
            self.fail_on = None
            raise KeyboardInterrupt("killed in the middle of training")
        with open(run_dir / "metrics.jsonl", "a") as fh:
            fh.write(json.dumps({"update": 2, "env_steps": exp.run.total_steps}) + "\n")
        (run_dir / "policy").mkdir()
        (run_dir / "policy" / "experiment.json").write_text("{}")

    def evaluate(self, run_dir, episodes, native_check, workers):
        name = Path(run_dir).parent.name
        self.calls.append(("eval", name))
        seeds = [{"seed_index": s, "metrics": {"success": 0.25 * s}} for s in range(2)]
        ev = {"experiment": name, "episodes": episodes, "native": {"checked": native_check},
              "seeds": seeds}
        (Path(run_dir) / "eval.json").write_text(json.dumps(ev))
        return ev

    def compare(self, env, episodes, planners, env_overrides, native_check, workers, log,
                wait_for_device):
        assert wait_for_device is None  # one after the other: nothing shares the card
        drawn = (env_overrides or {}).get("layout_max_boxes", 0) > 0
        self.calls.append(("baselines", "layouts") if drawn else ("baselines",))
        return {"episodes": episodes, "planners": {p: {} for p in planners}}

    def time_policies(self, run_dirs, episodes):
        self.calls.append(("time", tuple(Path(d).parent.name for d in run_dirs)))
        return {Path(d).parent.name: {"seconds_per_query": 1e-3} for d in run_dirs}

    def report(self, runs_dir, out, evaluate, episodes, log, protocol):
        self.calls.append(("report",) if protocol == "ours" else ("report", protocol))
        (Path(out) / "index.md").write_text("# report\n")
        return "report"

    def install(self, monkeypatch):
        from textile_mjx import evaluate, report, train

        monkeypatch.setattr(train, "run", self.train)
        monkeypatch.setattr(evaluate, "evaluate_run", self.evaluate)
        monkeypatch.setattr(compare, "compare", self.compare)
        monkeypatch.setattr(compare, "time_policies", self.time_policies)
        monkeypatch.setattr(report, "build_report", self.report)
        monkeypatch.setattr(reproduce_run, "_drop_compiled",
                            lambda: self.dropped.append(len(self.calls)))
        return self


def _cfg(tmp_path, **kw):
    base = {"out": tmp_path / "out", "seeds": 2, "episodes": 3, "workers": 0, "progress": False}
    return reproduce.ReproduceConfig(**{**base, **kw})


def test_an_interrupted_reproduce_redoes_nothing_finished(tmp_path, monkeypatch):
    fakes = Fakes(fail_on=experiments.EXPERIMENTS[2]).install(monkeypatch)
    lines: list[str] = []
    cfg = _cfg(tmp_path)
    with pytest.raises(KeyboardInterrupt):
        reproduce.reproduce(cfg, backend="cpu", log=lines.append)
    first, second, third = experiments.EXPERIMENTS[:3]
    assert fakes.calls == [("train", first, False), ("eval", first),
                           ("train", second, False), ("eval", second), ("train", third, False)]
    assert fakes.dropped == [2, 4]  # the compiled programs go after each experiment
    assert lines[0].startswith("reproduce: 12 experiment(s) x 2 seed(s), profile cpu")
    assert "1 at a time" in lines[0]
    assert lines[1] == f"[1/12] {first}: training 2 seed(s) x 1,000,000 env steps (ppo, reach)"
    assert lines[3].startswith(f"[1/12] {first}: held-out success per seed 0.00, 0.25 "
                               "(mean 0.12, 3 spools); ")
    # the second call: the third resumes from its checkpoint, the rest is trained; nothing
    # finished is trained or evaluated again
    fakes.calls.clear()
    lines.clear()
    done = reproduce.reproduce(cfg, backend="cpu", log=lines.append)
    rest = experiments.EXPERIMENTS[3:]
    assert fakes.calls[:2] == [("train", third, True), ("eval", third)]
    assert fakes.calls[2:-3] == [c for n in rest for c in (("train", n, False), ("eval", n))]
    assert fakes.calls[-3:] == [("baselines",), ("time", experiments.EXPERIMENTS), ("report",)]
    assert lines[1] == f"[1/12] {first}: held-out success per seed 0.00, 0.25 (mean 0.12, " \
                       "3 spools); done before"
    assert lines[3].startswith(f"[3/12] {third}: resuming 2 seed(s)")
    assert set(done.success) == set(experiments.EXPERIMENTS) and done.profile == "cpu"
    written = json.loads((cfg.out / "runs" / "baselines.json").read_text())
    assert set(written["policies"]) == set(experiments.EXPERIMENTS)
    # a third call only rebuilds the report; more held-out spools evaluate again
    fakes.calls.clear()
    reproduce.reproduce(cfg, backend="cpu", log=lines.append)
    assert fakes.calls == [("report",)]
    fakes.calls.clear()
    reproduce.reproduce(_cfg(tmp_path, experiments=(first,), episodes=4), backend="cpu",
                        log=lines.append)
    assert fakes.calls == [("eval", first), ("baselines",), ("time", (first,)), ("report",)]


def test_layout_experiments_get_baselines_of_their_own_layouts(tmp_path, monkeypatch):
    """The policies trained on drawn layouts are timed beside the planners on their held-out
    layouts (``layout_baselines.json``), the others beside those on the paper's cell."""
    from textile_mjx.reproduce import steps

    fakes = Fakes().install(monkeypatch)
    names = ("em_sac", "layout_em_sac", "layout_em_ppo")
    cfg = _cfg(tmp_path, experiments=names)
    reproduce.reproduce(cfg, backend="cpu", log=lambda _m: None)
    assert fakes.calls[-5:] == [("baselines",), ("time", ("em_sac",)), ("baselines", "layouts"),
                                ("time", ("layout_em_sac", "layout_em_ppo")), ("report",)]
    cell = json.loads((cfg.out / "runs" / "baselines.json").read_text())
    drawn = json.loads((cfg.out / "runs" / "layout_baselines.json").read_text())
    assert set(cell["policies"]) == {"em_sac"}
    assert set(drawn["policies"]) == {"layout_em_sac", "layout_em_ppo"}
    fakes.calls.clear()
    reproduce.reproduce(cfg, backend="cpu", log=lambda _m: None)
    assert fakes.calls == [("report",)]
    # only layout experiments: no cell baselines; ranges that differ: a named error up front
    sets = steps.query_sets([experiments.load("layout_em_ppo")])
    assert [q.file for q in sets] == ["layout_baselines.json"]
    assert sets[0].overrides["layout_max_boxes"] == 4
    other = experiments.load("layout_em_ppo", {"env.layout_spool_gap": 0.05})
    with pytest.raises(reproduce.ReproduceError, match="different ranges"):
        steps.query_sets([experiments.load("layout_em_sac"), other])


_MAPPINGS = """
import sys
import jax, jax.numpy as jnp
from textile_mjx.reproduce import run
def mappings():
    with open("/proc/self/maps") as f:
        return sum(1 for _ in f)
before = mappings()
for k in range(10):
    def f(x, k=k):
        for i in range(60):
            x = jnp.sort(jnp.sin(x * (k + i)) @ x.T, axis=i % 2) + jnp.cumsum(x, axis=0)
        return x
    jax.jit(f)(jnp.ones((8, 8))).block_until_ready()
compiled = mappings()
run._drop_compiled()
print(before, compiled, mappings())
"""


@pytest.mark.skipif(not Path("/proc/self/maps").is_file(), reason="needs Linux's /proc")
def test_dropping_the_compiled_programs_gives_their_memory_mappings_back():
    """What keeps the CPU reproduce's one process under ``vm.max_map_count``."""
    out = subprocess.run([sys.executable, "-c", _MAPPINGS], capture_output=True, text=True,
                         timeout=300, env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert out.returncode == 0, out.stderr[-2000:]
    before, compiled, dropped = map(int, out.stdout.split())
    assert compiled - before > 150  # ten programs' code and data
    assert dropped - before < (compiled - before) / 2


def test_run_state_is_read_off_the_files(tmp_path):
    exp = experiments.load("ppo", {"run.seeds": 2})
    run_dir = tmp_path / "ppo" / reproduce.RUN_ID
    assert reproduce.run_state(run_dir, exp) == "new"
    run_dir.mkdir(parents=True)
    (run_dir / "experiment.json").write_text(json.dumps(exp.to_dict()))
    assert reproduce.run_state(run_dir, exp) == "restart"  # killed before its first checkpoint
    (run_dir / "checkpoints" / "3.orbax-checkpoint-tmp-1").mkdir(parents=True)
    assert reproduce.run_state(run_dir, exp) == "restart"  # a checkpoint cut short
    (run_dir / "checkpoints" / "2").mkdir()
    assert reproduce.run_state(run_dir, exp) == "resume"
    (run_dir / "policy").mkdir()
    (run_dir / "policy" / "experiment.json").write_text("{}")
    steps = exp.run.total_steps
    (run_dir / "metrics.jsonl").write_text(json.dumps({"env_steps": steps - 1}) + "\n")
    assert reproduce.run_state(run_dir, exp) == "resume"  # stopped by its time limit
    (run_dir / "metrics.jsonl").write_text(json.dumps({"env_steps": steps}) + "\n{\"env_")
    assert reproduce.run_state(run_dir, exp) == "trained"
    other = experiments.load("ppo", {"run.seeds": 3})
    with pytest.raises(reproduce.ReproduceError, match="another configuration"):
        reproduce.run_state(run_dir, other)


def test_bad_reproduce_input_is_a_named_error(tmp_path, monkeypatch, capsys):
    fakes = Fakes().install(monkeypatch)
    with pytest.raises(reproduce.ReproduceError, match="seeds must be an integer >= 1"):
        reproduce.ReproduceConfig(seeds=0)
    with pytest.raises(profiles.UnknownProfileError, match="valid: gpu, cpu, paper, none, auto"):
        reproduce.ReproduceConfig(profile="tpu")
    for jobs in (0, 1.5, True):
        with pytest.raises(reproduce.ReproduceError, match="jobs must be an integer >= 1"):
            reproduce.ReproduceConfig(jobs=jobs)
    with pytest.raises(experiments.UnknownExperimentError, match="valid: ppo, sac"):
        reproduce.reproduce(_cfg(tmp_path, experiments=("ppo", "a3c")), backend="cpu")
    with pytest.raises(experiments.ExperimentError, match="unknown agent option"):
        reproduce.reproduce(_cfg(tmp_path, overrides={"agent.lr": 1.0}), backend="cpu")
    for argv, message in ((["--seeds", "0"], "seeds must be an integer >= 1"),
                          (["--profile", "tpu"], "unknown profile 'tpu'"),
                          (["--jobs", "0"], "jobs must be an integer >= 1"),
                          (["--experiments", "ppo,a3c"], "unknown experiment 'a3c'"),
                          (["--set", "run.total_steps=-1"], "run.total_steps must be")):
        assert cli.main(["reproduce", "--out", str(tmp_path / "cli"), *argv]) == cli.BAD_INPUT
        assert message in capsys.readouterr().err
    # a folder of another configuration: an error before anything trains
    cfg = _cfg(tmp_path, experiments=("sac", "ppo"))
    run_dir = cfg.out / "runs" / "ppo" / reproduce.RUN_ID
    run_dir.mkdir(parents=True)
    (run_dir / "experiment.json").write_text(json.dumps({"name": "ppo"}))
    with pytest.raises(reproduce.ReproduceError, match="another configuration"):
        reproduce.reproduce(cfg, backend="cpu", log=lambda _m: None)
    assert cli.main(["reproduce", "--out", str(cfg.out), "--experiments", "sac,ppo",
                     "--no-progress"]) == cli.BAD_INPUT
    assert "holds a run of another configuration" in capsys.readouterr().err
    assert fakes.calls == []


def test_the_profile_follows_the_device_unless_one_is_asked_for(capsys, monkeypatch):
    assert profiles.pick(None, backend="cpu") == profiles.pick("auto", backend="cpu") == "cpu"
    assert profiles.pick(None, backend="gpu") == profiles.pick("auto", backend="tpu") == "gpu"
    assert profiles.pick("cpu", backend="gpu") == "cpu"
    assert profiles.pick("none", backend="gpu") == "none"
    # the experiments train one after the other on a CPU, all at once on an accelerator
    assert reproduce.default_jobs("cpu") == 1
    assert reproduce.default_jobs("gpu") == reproduce.ALL_JOBS == len(experiments.EXPERIMENTS)
    with pytest.raises(profiles.UnknownProfileError, match="valid: gpu, cpu, paper, none, auto"):
        profiles.pick("h100", backend="cpu")
    # the CPU profile is the files themselves; the GPU one changes the PPO and DDPG families
    assert profiles.load_profile("cpu").overrides == {}
    gpu = profiles.load_profile("gpu")
    assert {n for n in experiments.EXPERIMENTS if gpu.of(n)} == {"ppo", "ea_ppo", "ddpg",
                                                                  "ea_ddpg", "em_ddpg"}
    assert {gpu.of(n)["agent.tau"] for n in ("ddpg", "ea_ddpg", "em_ddpg")} == {0.001}
    assert profiles.load("sac", "gpu") == experiments.load("sac")
    assert profiles.load("em_ppo", "gpu") == experiments.load("em_ppo")  # GPU-sized already
    exp = profiles.load("ea_ppo", "gpu", {"run.total_steps": 4096, "agent.num_envs": 512})
    assert (exp.agent.num_envs, exp.agent.batch_size, exp.run.total_steps) == (512, 256, 4096)
    # train says which profile it took, first; explicit options win; a bad name is an error
    from textile_mjx import train

    trained = []
    monkeypatch.setattr(train, "run", lambda exp, **_: trained.append(exp))
    assert cli.main(["train", "ea_ppo", "--profile", "gpu", "--steps", "4096", "--no-progress",
                     "--set", "agent.num_envs=512"]) == 0
    first = capsys.readouterr().out.splitlines()[0]
    assert first == ("profile: gpu (asked for): agent.batch_size, agent.num_envs, "
                     "run.eval_every, run.total_steps from the profile, explicit options "
                     "winning")
    assert (trained[0].agent.num_envs, trained[0].agent.batch_size,
            trained[0].run.total_steps, trained[0].run.eval_every) == (512, 256, 4096, 12)
    assert cli.main(["train", "em_ppo", "--no-progress"]) == 0  # this CPU: the file
    assert capsys.readouterr().out.splitlines()[0] == (
        "profile: cpu (this device's): the experiment file as it is")
    assert trained[1] == experiments.load("em_ppo")
    assert cli.main(["train", "ppo", "--profile", "h100"]) == cli.BAD_INPUT
    assert "unknown profile 'h100'" in capsys.readouterr().err


def test_a_profile_with_an_unknown_experiment_or_key_is_a_named_error(tmp_path):
    (tmp_path / "gpu.toml").write_text("[a3c]\nagent.num_envs = 8\n")
    with pytest.raises(experiments.ExperimentError, match=r"\[a3c\]: unknown experiment"):
        profiles.load_profile("gpu", tmp_path)
    (tmp_path / "gpu.toml").write_text("[ppo]\nagent.num_env = 8\n")
    with pytest.raises(experiments.ExperimentError, match=r"\[ppo\]: unknown agent option"):
        profiles.load_profile("gpu", tmp_path)
    (tmp_path / "gpu.toml").write_text("[ppo]\nnum_envs = 8\n")
    with pytest.raises(experiments.ExperimentError, match="not a section"):
        profiles.load_profile("gpu", tmp_path)



_ABSENT = object()


def _flat(exp: experiments.Experiment) -> dict:
    """Every setting of ``exp`` as ``{"section.key": value}`` (env: the file's and overrides')."""
    out = {f"agent.{k}": v for k, v in dataclasses.asdict(exp.agent).items()}
    out.update({f"run.{k}": v for k, v in dataclasses.asdict(exp.run).items()})
    out.update({f"env.{k}": v for k, v in exp.env_overrides.items()})
    return out


def test_the_paper_profile_changes_only_what_its_tables_name():
    """Each experiment under ``paper`` differs from its file in the keys of its table only,
    and each of those takes the table's value."""
    with open(profiles.PROFILES_DIR / "paper.toml", "rb") as fh:
        tables = tomllib.load(fh)
    paper = profiles.load_profile("paper")  # validated whole: every table, every key
    assert "paper" in profiles.PROFILES and profiles.pick("paper", backend="gpu") == "paper"
    assert set(tables) == set(paper.overrides) == set(experiments.EXPERIMENTS)
    for name in experiments.EXPERIMENTS:
        listed = {f"{section}.{key}": tuple(v) if isinstance(v, list) else v
                  for section, values in tables[name].items() for key, v in values.items()}
        assert set(paper.of(name)) == set(listed), name
        under, file = _flat(profiles.load(name, "paper")), _flat(experiments.load(name))
        differing = {k for k in under.keys() | file.keys()
                     if under.get(k, _ABSENT) != file.get(k, _ABSENT)}
        assert differing and differing <= set(listed), (name, sorted(differing - set(listed)))
        assert {k: under[k] for k in listed} == listed, name
    # explicit options still win over it
    exp = profiles.load("sac", "paper", {"run.total_steps": 4096})
    assert (exp.run.total_steps, exp.agent.num_envs) == (4096, 16)


def test_under_the_paper_profile_the_aids_are_off_and_the_last_policy_is_judged():
    for name in experiments.EXPERIMENTS:
        exp, file = profiles.load(name, "paper"), experiments.load(name)
        cfg = envs.default_config(exp.env, **exp.env_overrides)
        assert (cfg.explore_start_prob, cfg.goal_direction_scale) == (0.0, 0.0), name
        assert exp.run.keep_best is False and exp.run.track_best is True, name
        # what the profile turns off is on in the file
        assert file.env_overrides["explore_start_prob"] > 0, name
        assert file.env_overrides["goal_direction_scale"] > 0 and file.run.keep_best, name


def test_reproduce_no_baselines_parses_and_skips_the_baselines(tmp_path, monkeypatch):
    parser = cli_options.build_parser("textile_mjx")
    assert parser.parse_args(["reproduce", "--no-baselines", "--profile", "paper"]).no_baselines
    assert not parser.parse_args(["reproduce"]).no_baselines
    # the command line hands it to the config
    monkeypatch.delenv(reproduce.SHARED_CARD[0], raising=False)  # cli.main sets it; put back
    real, got = reproduce.reproduce, []
    monkeypatch.setattr(reproduce, "reproduce", lambda cfg: got.append(cfg))
    assert cli.main(["reproduce", "--out", str(tmp_path / "cli"), "--no-baselines",
                     "--profile", "paper", "--no-progress"]) == 0
    assert (got[0].baselines, got[0].profile) == (False, "paper")
    # and the reproduce trains, evaluates and reports, with no baselines planned or timed
    fakes = Fakes().install(monkeypatch)
    lines: list[str] = []
    cfg = _cfg(tmp_path, experiments=("ppo", "sac"), profile="paper", baselines=False)
    assert real(cfg, backend="cpu", log=lines.append).profile == "paper"
    assert fakes.calls == [("train", "ppo", False), ("eval", "ppo"), ("train", "sac", False),
                           ("eval", "sac"), ("report", "paper")]
    assert lines[0].startswith("reproduce: 2 experiment(s) x 2 seed(s), profile paper "
                               "(changing ppo, sac)")
    assert "reproduce: no baselines (--no-baselines)" in lines
    assert not (cfg.out / "runs" / "baselines.json").exists()
    saved = json.loads((cfg.out / "runs" / "sac" / reproduce.RUN_ID / "experiment.json")
                       .read_text())
    assert saved["run"]["keep_best"] is False and saved["agent"]["num_envs"] == 16

# ----------------------------------------------------------------------------- slow
#: one update of every experiment, tiny networks where the keys are common to the algorithms
TINY = ["run.total_steps=1", "run.eval_episodes=0", "run.checkpoint_every=1",
        "env.episode_length=12", "agent.num_envs=4", "agent.batch_size=32"]


def _files(out: Path, names) -> None:
    assert (out / "index.md").is_file() and (out / "metrics.md").is_file()
    for name in names:
        ev = json.loads((out / "runs" / name / reproduce.RUN_ID / "eval.json").read_text())
        assert ev["episodes"] == 2 and ev["native"]["checked"] and len(ev["seeds"]) == 1
    bl = json.loads((out / "runs" / "baselines.json").read_text())
    assert set(bl["planners"]) == set(compare.PLANNERS) and set(bl["policies"]) == set(names)


@pytest.mark.slow
def test_reproduce_two_experiments_end_to_end_and_again(tmp_path):
    """The command line, two experiments side by side (a process each, as on a GPU): every
    file written; a second call redoes nothing."""
    args = [sys.executable, "-m", "textile_mjx", "reproduce", "--seeds", "1", "--profile", "cpu",
            "--out", str(tmp_path), "--episodes", "2", "--experiments", "ppo,em_sac",
            "--jobs", "2", "--no-progress", *(a for s in TINY for a in ("--set", s))]
    first = subprocess.run(args, capture_output=True, text=True, timeout=3000)
    assert first.returncode == 0, first.stderr[-3000:]
    assert "[2/2] em_sac: training 1 seed(s) x 1 env steps (sac, reach_em)" in first.stdout
    _files(tmp_path, ("ppo", "em_sac"))
    again = subprocess.run(args, capture_output=True, text=True, timeout=3000)
    assert again.returncode == 0, again.stderr[-3000:]
    assert again.stdout.count("done before") == 3, again.stdout  # two runs, the baselines
    assert "training" not in again.stdout and "evaluating" not in again.stdout


@pytest.mark.slow
def test_make_reproduce_all_twelve_with_tiny_budgets(tmp_path):
    sets = " ".join(f"--set {s}" for s in TINY)
    done = subprocess.run(["make", "reproduce", "SEEDS=1", "PROFILE=cpu", f"OUT={tmp_path}",
                           "EPISODES=2", f"ARGS=--no-progress {sets}"],
                          capture_output=True, text=True, timeout=6000,
                          cwd=Path(__file__).resolve().parent.parent)
    assert done.returncode == 0, done.stderr[-3000:]
    _files(tmp_path, experiments.EXPERIMENTS)
    assert "profile cpu (the files as they are)" in done.stdout


def test_the_multi_process_service_is_found_by_its_control_pipe(tmp_path):
    env = {"CUDA_MPS_PIPE_DIRECTORY": str(tmp_path)}
    assert not reproduce.mps_running(env)
    (tmp_path / "control").touch()
    assert reproduce.mps_running(env)
    assert not reproduce.mps_running({"CUDA_MPS_PIPE_DIRECTORY": str(tmp_path / "none")})
