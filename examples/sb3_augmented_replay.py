"""Symmetric data augmentation for any stable-baselines3 off-policy agent, and how equivariant it becomes.

Trains SAC (or TD3) twice on a GMDP task, with SB3's own replay buffer and with
``agents.augmented_replay.AugmentedReplayBuffer`` (every sampled batch transformed by random elements of
the env's symmetry group), then measures each policy's equivariance gap
``|pi(rho_S(g) s) - rho_A(g) pi(s)|`` with ``gmdp_envs.policy_equivariance`` at states its evaluation
episode visited.

    python examples/sb3_augmented_replay.py --steps 5000
    python examples/sb3_augmented_replay.py --algo td3 --env GMDP/PointMass2D-v0 --group D4
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
from stable_baselines3 import SAC, TD3

import gmdp_envs
from agents.augmented_replay import AugmentedReplayBuffer
from agents.group_choice import resolve_group

ALGOS = {"sac": SAC, "td3": TD3}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Command-line options."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="GMDP/PointMass3D-1ball-v0", help="a GMDP env id")
    p.add_argument("--algo", choices=sorted(ALGOS), default="sac", help="SB3 algorithm (default sac)")
    p.add_argument("--group", default="auto", help="finite group to augment with (default: the env's default)")
    p.add_argument("--steps", type=int, default=2000, help="training steps of each model (default 2000)")
    p.add_argument("--probe-states", type=int, default=8, help="visited states the probe uses (default 8)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.env not in gym.registry or not args.env.startswith("GMDP/"):
        p.error(f"--env must be a GMDP id; allowed: {', '.join(gmdp_envs.ENV_IDS)}")
    if args.steps < 1 or args.probe_states < 1:
        p.error("--steps and --probe-states must be >= 1")
    return args


def evaluate(model, env: gym.Env, seed: int) -> tuple[float, np.ndarray]:
    """Return of one deterministic episode, and the observations it visited."""
    obs, _ = env.reset(seed=seed)
    visited, total, done = [obs], 0.0, False
    while not done:
        obs, r, term, trunc, _ = env.step(model.predict(obs, deterministic=True)[0])
        visited.append(obs)
        total += float(r)
        done = term or trunc
    return total, np.stack(visited)


def main(argv: list[str] | None = None) -> dict[str, gmdp_envs.EquivarianceGap]:
    """Train both models, print return and equivariance gap of each; return the gaps by buffer name."""
    args = parse_args(argv)
    env = gym.make(args.env)
    sym = env.unwrapped.symmetry
    group = resolve_group(sym, args.group)  # "auto" -> a name; both policies are probed under it
    augmented = {"replay_buffer_class": AugmentedReplayBuffer,
                 "replay_buffer_kwargs": {"symmetry": sym, "group": group}}
    gaps = {}
    for name, extra in (("ReplayBuffer", {}), ("AugmentedReplayBuffer", augmented)):
        model = ALGOS[args.algo]("MlpPolicy", env, learning_starts=min(100, args.steps), batch_size=64,
                                 policy_kwargs={"net_arch": [64, 64]}, seed=args.seed, verbose=0, **extra)
        model.learn(total_timesteps=args.steps)
        ret, visited = evaluate(model, gym.make(args.env), args.seed + 100)
        states = visited[np.linspace(0, len(visited) - 1, args.probe_states).round().astype(int)]
        gaps[name] = gmdp_envs.policy_equivariance(lambda s: model.predict(s, deterministic=True)[0], sym,
                                                   group, states)
        print(f"{args.algo} + {name:<21s} after {args.steps} steps: return {ret:7.1f}, equivariance gap under "
              f"{group} mean {gaps[name].mean:.3f} max {gaps[name].max:.3f}")
    return gaps


if __name__ == "__main__":
    main()
