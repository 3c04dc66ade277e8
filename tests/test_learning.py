"""Learning: an experiment reaches a real success rate on held-out spool positions on the CPU.

In the default suite: ``em_sac``, the ``make train`` default (EM reward, SAC with the K-FAC
natural gradient, 128 envs, exploring starts and the goal-direction observation), exactly as
configured but for a budget of 76.8k env steps (12 compiled calls) and 64 held-out spool
positions that no training episode uses. Measured on a 2-core CPU with this config, 3 seeds
vmapped together: held-out success 1.00 1.00 1.00 (32 positions) at 25.6k env steps and at every
evaluation after it to 102k. Without the two env extensions 1 or 2 of every 3 seeds never
succeeded (BENCHMARKS.md, "Exploring starts").

Marked slow, ``ea_ppo`` (EA state and reward, PPO with Table 3's learning rate and gamma)
with 128 envs x 16 steps per rollout, minibatches of 256 instead of Table 3's 64, a budget of
1.5M env steps per seed and 64 held-out spool positions that no training episode uses. The run
is the real one: the runner, its evaluation, its files.

Marked slow: PPO on this task is seed-sensitive on the CPU budget. Measured on a 2-core CPU
with this config, one seed: held-out success 0.56 at 666k env steps, 0.70 at 800k (about 5.5
minutes); other configs and seeds ranged from 0.00 to 0.97 at 500k-800k. ``make test-slow``
runs it.
"""

from __future__ import annotations

import numpy as np
import pytest

from textile_mjx import experiments, train

EM_SAC_OVERRIDES = {"run.total_steps": 76_800, "run.eval_episodes": 64, "run.seed": 0,
                    "run.seeds": 1, "run.eval_every": 10**6, "run.checkpoint_every": 10**6}
OVERRIDES = {"agent.batch_size": 256, "agent.num_envs": 128, "agent.unroll_length": 16,
             "run.total_steps": 1_500_000, "run.eval_episodes": 64, "run.eval_every": 10**6,
             "run.checkpoint_every": 10**6}


@pytest.mark.slow
def test_ea_ppo_reaches_80_percent_on_held_out_spools(tmp_path):
    exp = experiments.load("ea_ppo", OVERRIDES)
    result = train.run(exp, runs_dir=tmp_path, progress=False, log=lambda *_: None)
    success = float(np.mean(result.final_eval["success"]))
    collision = float(np.mean(result.final_eval["collision"]))
    assert success >= 0.8, f"held-out success {success:.2f} (collision {collision:.2f})"
    assert success + collision <= 1.0 + 1e-6


def test_em_sac_with_kfac_reaches_80_percent_on_held_out_spools(tmp_path):
    exp = experiments.load("em_sac", EM_SAC_OVERRIDES)
    assert exp.agent.optimizer == "kfac"
    result = train.run(exp, runs_dir=tmp_path, progress=False, log=lambda *_: None)
    assert result.env_steps >= 76_800
    success = float(np.mean(result.final_eval["success"]))
    collision = float(np.mean(result.final_eval["collision"]))
    assert success >= 0.8, f"held-out success {success:.2f} (collision {collision:.2f})"
    assert success + collision <= 1.0 + 1e-6
