"""The peer a reader would compare with: stable-baselines3 SAC (PyTorch, CPU) on the same task.

``python -m textile_mjx.bench.peer [--exp sac] [--profile none] [--backend native] ...`` trains
SB3's ``SAC`` on one Gymnasium env, evaluating its deterministic policy on the experiment's
held-out spool positions (:func:`textile_mjx.agents.evaluation.held_out_targets`, the set our
trainers evaluate on) every ``--eval-every`` env steps, and stops at the first evaluation at or
above ``--threshold`` (or at ``--steps`` / ``--time-limit``). The env is the experiment's
(``experiments/<exp>.toml``: variant and env config), stepped by

* ``native`` (default): :class:`~textile_mjx.envs.native_gym.NativeReachGym`, mink IK and
  native MuJoCo geometry per step, the paper's kind of stack (a simulator + SB3);
* ``jax``: :class:`~textile_mjx.envs.gym_adapter.TextileReachGym`, our jitted env, one at a time.

The experiment is loaded under ``--profile`` (default ``none``: the file as it is; ``paper``:
the paper protocol of ``experiments/profiles/paper.toml``, no training aids and [256, 256]
networks, see docs/protocols.md). SAC's settings: Table 3's (learning rate 3e-4, batch 256,
gamma 0.99, tau 0.005), the experiment's hidden sizes, SB3's defaults otherwise (one gradient
step per env step after 100 random steps, a 10^6 replay buffer, the entropy coefficient
learnt). Wall-clock counts training only (the evaluations are timed apart); env steps/s = env
steps / training wall-clock. ``--seed 0 1 2`` trains each seed in turn; the rows, one per seed,
are merged into ``--out`` (BENCHMARKS.md) under section "peer". Needs the ``peer`` extra
(``pip install -e .[peer]``: torch, stable-baselines3).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["HEADER", "env_rate", "evaluate_policy", "main", "peer_experiment", "peer_row",
           "train_peer"]

HEADER = ["peer", "env steps/s (training)", "env steps to threshold", "wall s to threshold",
          "held-out success per evaluation (env steps)", "final held-out success",
          "final collision", "settings"]


def _gym(exp, backend: str):
    from textile_mjx.envs.gym_adapter import TextileReachGym
    from textile_mjx.envs.native_gym import NativeReachGym

    cls = {"native": NativeReachGym, "jax": TextileReachGym}.get(backend)
    if cls is None:
        raise ValueError(f"unknown backend {backend!r}; valid: native, jax")
    return cls(env=exp.make_env())


def env_rate(exp_name: str = "sac", backend: str = "native", steps: int = 2_000,
             seed: int = 0) -> float:
    """Env steps/s of one Gymnasium env of ``backend`` under uniform random actions (resets
    included, compile excluded)."""
    from textile_mjx import experiments

    g = _gym(experiments.load(exp_name), backend)
    rng = np.random.default_rng(seed)
    g.reset(seed=seed)
    g.step(np.zeros(3, np.float32))  # compile
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = g.step(rng.uniform(-1, 1, 3).astype(np.float32))
        if terminated or truncated:
            g.reset()
    return steps / (time.perf_counter() - t0)


def evaluate_policy(model, gym_env, targets: np.ndarray, seed: int = 0) -> dict[str, float]:
    """Held-out success, collision and episode length of ``model``'s deterministic policy:
    one episode per B in ``targets`` (n, 3), each from a reset with that target."""
    success = collision = length = 0.0
    for i, b in enumerate(targets):
        obs, _ = gym_env.reset(seed=seed + i, options={"target": b})
        terminated = truncated = False
        while not (terminated or truncated):  # the env truncates at its time limit
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = gym_env.step(action)
            length += 1
        success += info["success"]
        collision += info["collision"]
    n = len(targets)
    return {"success": success / n, "collision": collision / n, "length": length / n}


def peer_experiment(exp_name: str = "sac", profile: str = "none"):
    """The SAC experiment ``exp_name`` under ``profile`` (:func:`textile_mjx.profiles.load`)
    whose env and settings the peer takes.

    Raises:
        ValueError: the experiment is not a SAC one.
        textile_mjx.profiles.UnknownProfileError: ``profile`` is not one of its choices.
    """
    from textile_mjx import profiles

    exp = profiles.load(exp_name, profiles.pick(profile))
    if exp.algorithm != "sac":
        raise ValueError(f"the peer is SB3 SAC: experiment {exp_name!r} is {exp.algorithm}")
    return exp


def train_peer(exp_name: str = "sac", backend: str = "native", threshold: float = 0.9,
               steps: int = 200_000, eval_every: int = 5_000, episodes: int = 32,
               time_limit_s: float = 3600.0, seed: int = 0, log_path: Path | None = None,
               log=print, profile: str = "none") -> dict:
    """Train SB3 SAC (see the module docstring); returns the run's record."""
    import torch
    from stable_baselines3 import SAC

    from textile_mjx.agents import evaluation

    exp = peer_experiment(exp_name, profile)
    if not 0 < threshold <= 1 or steps <= 0 or eval_every <= 0 or episodes <= 0:
        raise ValueError("need 0 < threshold <= 1 and positive steps, eval_every, episodes")
    train_env, eval_env = _gym(exp, backend), _gym(exp, backend)
    for g in (train_env, eval_env):  # compile the env's jitted parts outside the clock
        g.reset(seed=seed)
        g.step(np.zeros(3, np.float32))
    targets = np.asarray(evaluation.held_out_targets(eval_env.env, episodes))
    agent = exp.agent
    torch.manual_seed(seed)
    model = SAC("MlpPolicy", train_env, learning_rate=agent.learning_rate,
                batch_size=agent.batch_size, gamma=agent.gamma, tau=agent.tau, seed=seed,
                policy_kwargs={"net_arch": list(agent.hidden_sizes)}, device="cpu", verbose=0)
    history, wall, reached = [], 0.0, None
    fh = open(log_path, "w") if log_path else None
    try:
        while model.num_timesteps < steps and wall < time_limit_s:
            t0 = time.perf_counter()
            model.learn(total_timesteps=eval_every, reset_num_timesteps=False)
            wall += time.perf_counter() - t0
            t0 = time.perf_counter()
            ev = evaluate_policy(model, eval_env, targets)
            row = {"env_steps": model.num_timesteps, "wall_s": round(wall, 2),
                   "eval_s": round(time.perf_counter() - t0, 2), **ev}
            history.append(row)
            log(json.dumps(row))
            if fh:
                fh.write(json.dumps(row) + "\n")
                fh.flush()
            if ev["success"] >= threshold:
                reached = row
                break
    finally:
        if fh:
            fh.close()
    return {"exp": exp_name, "backend": backend, "threshold": threshold, "episodes": episodes,
            "seed": seed, "history": history, "reached": reached, "profile": profile,
            "steps_per_s": history[-1]["env_steps"] / max(history[-1]["wall_s"], 1e-9)
            if history else 0.0,
            "torch_threads": torch.get_num_threads()}


def peer_row(rec: dict) -> list[str]:
    """The BENCHMARKS.md row of a :func:`train_peer` record."""
    hist, reached = rec["history"], rec["reached"]
    curve = " ".join(f"{h['success']:.2f} ({h['env_steps'] // 1000}k)" for h in hist)
    last = hist[-1] if hist else {"success": float("nan"), "collision": float("nan")}
    profile = rec.get("profile", "none")
    under = "" if profile == "none" else f" (profile {profile})"
    return [f"SB3 SAC on `{rec['exp']}`{under}, {rec['backend']} env",
            f"{rec['steps_per_s']:,.0f}",
            f"{reached['env_steps']:,}" if reached else f"- (not by {last.get('env_steps', 0):,})",
            f"{reached['wall_s']:,.0f}" if reached else "-",
            curve, f"{last['success']:.2f}", f"{last['collision']:.2f}",
            f"threshold {rec['threshold']:.2f} on {rec['episodes']} held-out spools; seed "
            f"{rec['seed']}; torch threads {rec['torch_threads']}"]


def main(argv: list[str] | None = None) -> int:
    """Command line: see the module docstring."""
    import argparse

    from textile_mjx import bench
    from textile_mjx.compile_cache import enable_compile_cache

    print(f"compile cache: {enable_compile_cache() or 'off'}", file=sys.stderr)
    p = argparse.ArgumentParser(prog="python -m textile_mjx.bench.peer", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--exp", default="sac", help="a SAC experiment (sac, ea_sac, em_sac)")
    p.add_argument("--profile", default="none", help="the experiment's profile: none (the "
                   "file), paper (the paper protocol), gpu, cpu")
    p.add_argument("--backend", default="native", choices=["native", "jax"])
    p.add_argument("--threshold", type=float, default=0.9)
    p.add_argument("--steps", type=int, default=200_000, help="env steps at most")
    p.add_argument("--eval-every", type=int, default=5_000)
    p.add_argument("--episodes", type=int, default=32, help="held-out spools per evaluation")
    p.add_argument("--time-limit", type=float, default=3600.0, help="training seconds at most")
    p.add_argument("--seed", type=int, nargs="+", default=[0],
                   help="seeds, trained one after another (a row each)")
    p.add_argument("--log", type=Path, help="write each evaluation as a JSON line here (with "
                   "several seeds: NAME.seedN.jsonl beside it)")
    p.add_argument("--out", default="BENCHMARKS.md", help="markdown file to update ('' skips)")
    args = p.parse_args(argv)
    if len(set(args.seed)) != len(args.seed):
        p.error(f"--seed repeats a seed: {args.seed}")
    try:
        peer_experiment(args.exp, args.profile)  # a bad name fails before anything trains
    except ValueError as err:
        p.error(str(err))
    rows = []
    for seed in args.seed:
        log_path = args.log
        if log_path is not None and len(args.seed) > 1:
            log_path = log_path.with_name(f"{log_path.stem}.seed{seed}{log_path.suffix}")
        rec = train_peer(args.exp, args.backend, args.threshold, args.steps, args.eval_every,
                         args.episodes, args.time_limit, seed, log_path,
                         profile=args.profile)
        rows.append(peer_row(rec))
        print("| " + " | ".join(rows[-1]) + " |")
    if args.out:
        out = Path(args.out)
        section = bench.Section("Peer: stable-baselines3 SAC on this CPU", HEADER, rows, [
            "wall s: training only (SB3's learn), evaluations excluded; env steps/s over the "
            "training wall-clock; success: deterministic policy on the held-out spools."])
        name = f"peer-{args.exp}-{args.backend}" + ("" if args.profile == "none"
                                                     else f"-{args.profile}")
        out.write_text(bench.merge(out.read_text() if out.exists() else "", name,
                                   bench.device_kind(), bench.render(section)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
