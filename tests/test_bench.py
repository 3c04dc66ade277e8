"""The training table read back from run folders (bench.training.run_row), resumed runs included."""

import json

import pytest

from textile_mjx import bench
from textile_mjx.bench import training


def _run_folder(tmp_path, rows, seeds=2):
    run = tmp_path / "em_sac" / "r"
    run.mkdir(parents=True)
    (run / "experiment.json").write_text(json.dumps({"name": "em_sac", "run": {"seeds": seeds}}))
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return run


def test_run_row_of_a_resumed_run_adds_its_parts(tmp_path):
    # part 1: 3 logged updates, clock 40 -> 60 s; part 2 (resumed): its clock restarts at 30 s
    rows = [
        {"update": 1, "env_steps": 1000, "wall_s": 40.0},
        {"update": 2, "env_steps": 2000, "wall_s": 50.0,
         "eval/success_per_seed": [0.95, 0.1], "eval/collision_per_seed": [0.0, 0.5]},
        {"update": 3, "env_steps": 3000, "wall_s": 60.0},
        {"update": 4, "env_steps": 4000, "wall_s": 30.0},
        {"update": 5, "env_steps": 6000, "wall_s": 35.0,
         "eval/success_per_seed": [1.0, 0.92], "eval/collision_per_seed": [0.0, 0.25]},
    ]
    row = training.run_row(_run_folder(tmp_path, rows))
    name, seeds, steps, wall, first, rate, succ, coll, reached, shown = row
    assert (name, seeds, steps) == ("em_sac", "2", "6,000")
    assert wall == "95"  # 60 + 35
    assert first == "40"
    # timed: (3000 - 1000) + (6000 - 4000) env steps x 2 seeds over (60 - 40) + (35 - 30) s
    assert rate == f"{8000 / 25:,.0f}"
    assert succ == "1.00 0.92"
    assert coll == "0.12"
    # seed 0 reached 90% in part 1 at 50 s; seed 1 in part 2, after part 1's 60 s
    assert reached == "2,000 (50 s) 6,000 (95 s)"
    assert shown == "experiment defaults (2 parts: resumed 1x)"


def test_run_row_without_evaluations(tmp_path):
    rows = [{"update": 1, "env_steps": 10, "wall_s": 5.0},
            {"update": 2, "env_steps": 20, "wall_s": 6.0}]
    row = training.run_row(_run_folder(tmp_path, rows, seeds=1), {"agent.num_envs": 8})
    assert row[6:] == ["-", "-", "-", "agent.num_envs=8"]


def test_run_row_names_what_the_run_changed_from_its_experiment_file(tmp_path):
    from textile_mjx import experiments

    exp = experiments.load("em_sac", {"agent.optimizer": "adam", "agent.learning_rate": 3e-4,
                                      "env.goal_direction_scale": 0.0, "run.seeds": 3})
    run = _run_folder(tmp_path, [{"update": 1, "env_steps": 10, "wall_s": 5.0}], seeds=3)
    (run / "experiment.json").write_text(json.dumps(exp.to_dict()))
    assert training.run_row(run)[-1] == ("agent.learning_rate=0.0003, agent.optimizer=adam, "
                                         "env.goal_direction_scale=0.0")
    same = experiments.load("em_sac", {"run.seeds": 3}).to_dict()
    (run / "experiment.json").write_text(json.dumps(same))
    assert training.run_row(run)[-1] == "experiment defaults"


def test_training_table_cli_names_a_folder_without_metrics(tmp_path):
    with pytest.raises(SystemExit):
        training.main([str(tmp_path), "--out", str(tmp_path / "B.md")])


def test_training_table_cli_merges_its_block(tmp_path):
    rows = [{"update": 1, "env_steps": 10, "wall_s": 5.0},
            {"update": 2, "env_steps": 20, "wall_s": 6.0, "eval/success_per_seed": [1.0, 0.5],
             "eval/collision_per_seed": [0.0, 0.0]}]
    run = _run_folder(tmp_path, rows)
    out = tmp_path / "B.md"
    out.write_text("# Benchmarks\n")
    training.main([str(run), "--out", str(out), "--note", "seven runs shared the card"])
    text = out.read_text()
    key = f"<!-- bench:training:{bench.device_kind()} -->"
    assert text.startswith("# Benchmarks\n") and key in text
    assert "| em_sac | 2 | 20 | 6 | 5 |" in text and "seven runs shared the card" in text


def test_compile_profile_rows_put_the_main_programs_first_and_sum_the_rest():
    from textile_mjx.bench.compile import HEADER, rows_of

    t = {"trace": 1.0, "lower": 0.5, "compile": 2.0}
    rec = {"experiment": "em_sac", "first_update_s": 12.34, "compiled": 5, "hits": 2,
           "programs": {"update": t, "init": t, "small_a": t, "small_b": t},
           "ops": {"init": 10, "update": 20}}
    rows = rows_of(rec, "warm")
    assert all(len(r) == len(HEADER) for r in rows)
    assert [r[4] for r in rows] == ["init", "update", "other"]
    assert rows[0][:4] == ["em_sac", "warm", "12.3", "5 / 2"] and rows[1][:4] == [""] * 4
    assert rows[2][5:] == ["2.00", "1.00", "4.00", "(2 programs)"] and rows[1][8] == "20"


def test_step_bytes_quick_section_has_both_clearances():
    from textile_mjx.bench import step_bytes

    section = step_bytes.step_bytes_bench(quick=True)
    steps = {r[0]: float(r[3]) for r in section.rows if r[1] == "step" and r[3] != "-"}
    assert set(steps) == {"exact", "certified"}
    assert steps["certified"] < steps["exact"]  # the point of the certified clearance
    assert "step_bytes" in bench.REGISTRY
