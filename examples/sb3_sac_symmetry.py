"""A third-party agent on a GMDP env: stable-baselines3 SAC, plus the env's symmetry.

Trains SAC briefly, prints the exact symmetry group and the observation/action fields that
``env.unwrapped.symmetry`` declares, and checks one transformed transition: stepping from
``rho_obs(g) s`` with ``rho_act(g) a`` lands on ``rho_obs(g)`` of the step from ``s`` with ``a``,
with the same reward. It also measures how far the (non-equivariant) SAC policy is from
equivariance, which is what a symmetry-aware agent would build in.

    python examples/sb3_sac_symmetry.py --steps 2000
    python examples/sb3_sac_symmetry.py --env GMDP/Reacher-easy-v0 --group D8
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.logger import Logger

import gmdp_envs


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Command-line options."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="GMDP/PointMass3D-1ball-v0", help="a GMDP env id")
    p.add_argument("--steps", type=int, default=500, help="SAC training steps (default 500)")
    p.add_argument("--group", default=None, help="finite group for the check (default: largest exact one)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads (default 1, as the agents' cpu presets: networks this small gain "
                        "nothing from more, and on a busy machine torch's spinning threads slow it down ~20x)")
    args = p.parse_args(argv)
    if args.env not in gym.registry or not args.env.startswith("GMDP/"):
        p.error(f"--env must be a GMDP id; allowed: {', '.join(gmdp_envs.ENV_IDS)}")
    if args.steps < 1:
        p.error("--steps must be >= 1")
    if args.threads < 1:
        p.error("--threads must be >= 1")
    return args


def main(argv: list[str] | None = None) -> float:
    """Train, print the symmetry, check one transformed transition; return its worst error."""
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    env = gym.make(args.env)
    sym = env.unwrapped.symmetry  # wrappers do not forward attributes: go through .unwrapped
    print(sym)

    model = SAC(
        "MlpPolicy",
        env,
        learning_starts=min(100, args.steps),
        batch_size=64,
        policy_kwargs={"net_arch": [64, 64]},
        seed=args.seed,
        verbose=0,
    )
    model.set_logger(Logger(folder=None, output_formats=[]))  # SB3's default makes a tempdir/SB3-<time> folder
    model.learn(total_timesteps=args.steps)
    obs, _ = env.reset(seed=args.seed + 100)
    done, total = False, 0.0
    while not done:  # one evaluation episode (1000 steps)
        obs, r, term, trunc, _ = env.step(model.predict(obs, deterministic=True)[0])
        total += float(r)
        done = term or trunc
    print(f"SAC after {args.steps} steps: evaluation return {total:.1f} (of 1000)")

    # One transformed transition, under the last (largest) element of the chosen exact group.
    name = args.group or sym.exact_groups()[-1]
    if not sym.is_exact(name):
        raise ValueError(f"group {name!r} is not exact for {args.env}; exact: {sym.exact_groups()}")
    rng = np.random.default_rng(args.seed)
    elements = sym.group(name).elements
    g = elements[rng.integers(1, len(elements))] if len(elements) > 1 else elements[0]
    base = env.unwrapped
    s, _ = base.reset(seed=args.seed)
    a = model.predict(s, deterministic=True)[0].astype(np.float64)
    s1, r, *_ = base.step(a)
    base.reset(options={"state": sym.rho_obs(g) @ s})
    gs1, gr, *_ = base.step(sym.rho_act(g) @ a)
    err = float(max(np.abs(gs1 - sym.rho_obs(g) @ s1).max(), abs(gr - r)))
    print(f"group {name} (order {len(elements)}), element det {np.linalg.det(g):+.0f}: "
          f"|s'(g s, g a) - g s'(s, a)| and reward difference <= {err:.1e}")
    # SAC itself is not equivariant: pi(g s) differs from g pi(s).
    pa = model.predict(sym.rho_obs(g) @ s, deterministic=True)[0]
    print(f"SAC policy equivariance gap |pi(g s) - g pi(s)| = {np.abs(pa - sym.rho_act(g) @ a).max():.3f}")
    return err


if __name__ == "__main__":
    main()
