"""Learning: an experiment reaches a real success rate on held-out spool positions on the CPU.

The experiment is ``ea_ppo`` (EA state and reward, PPO with Table 3's learning rate, gamma and
2048-transition rollout) with minibatches of 256 instead of Table 3's 64, a budget of 600k env
steps per seed (about two minutes of training on two CPU cores) and 64 held-out spool positions
that no training episode uses. The run is the real one: the runner, its evaluation, its files.
"""

from __future__ import annotations

import numpy as np

from textile_mjx import experiments, train

OVERRIDES = {"agent.batch_size": 256, "run.total_steps": 600_000, "run.eval_episodes": 64,
             "run.eval_every": 10**6, "run.checkpoint_every": 10**6}


def test_ea_ppo_reaches_80_percent_on_held_out_spools(tmp_path):
    exp = experiments.load("ea_ppo", OVERRIDES)
    result = train.run(exp, runs_dir=tmp_path, progress=False, log=lambda *_: None)
    success = float(np.mean(result.final_eval["success"]))
    collision = float(np.mean(result.final_eval["collision"]))
    assert success >= 0.8, f"held-out success {success:.2f} (collision {collision:.2f})"
    assert success + collision <= 1.0 + 1e-6
