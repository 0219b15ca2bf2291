"""The planner is a deterministic function of its noise; its outputs respect the action set."""

from __future__ import annotations

import torch

from agents.tdmpc.action_space import BoxGeometry
from agents.tdmpc.networks import TOLD, build_components
from agents.tdmpc.planner import PlanNoise, num_pi_trajs, plan

OBS, ACT, I, H, N, E = 6, 2, 3, 4, 40, 8
P = num_pi_trajs(0.05 * 5, N)  # a larger mixture than TD-MPC's so that policy trajectories take part


def model(seed: int = 0) -> TOLD:
    torch.manual_seed(seed)
    m = TOLD(build_components(OBS, ACT, 16, 32, 8), BoxGeometry(ACT))
    # Non-zero reward and Q heads (TD-MPC zero-inits them) so that the returns differ between candidates.
    for k in ("reward", "q1", "q2"):
        torch.nn.init.normal_(m.components[k].net[-1].weight, std=0.5)
    return m.eval()


def run(m: TOLD, obs: torch.Tensor, noise: PlanNoise, **kw):
    args = dict(horizon=H, std_floor=0.05, iterations=I, num_samples=N, num_elites=E, num_pi=P,
                temperature=0.5, momentum=0.1, min_std=0.05, max_std=2.0, discount=0.99)
    args.update(kw)
    return plan(m, obs, noise, **args)


def draw(seed: int) -> PlanNoise:
    return PlanNoise.draw(I, H, N, P, ACT, torch.Generator().manual_seed(seed))


def test_noise_layout() -> None:
    n = draw(0)
    assert n.pi_traj.shape == (H, P, ACT) and n.samples.shape == (I, H, N, ACT)
    assert n.value_pi.shape == (I, N + P, ACT) and n.elite_u.shape == () and n.explore.shape == (ACT,)
    assert 0 <= float(n.elite_u) < 1
    assert torch.equal(draw(3).samples, draw(3).samples)


def test_plan_is_deterministic_given_noise() -> None:
    m, obs = model(), torch.randn(OBS)
    a = run(m, obs, draw(1))
    b = run(m, obs, draw(1))
    assert torch.equal(a.action, b.action) and torch.equal(a.mean, b.mean) and torch.equal(a.std, b.std)
    c = run(m, obs, draw(2))
    assert not torch.equal(a.mean, c.mean)
    assert a.action.shape == (ACT,) and a.mean.shape == (H, ACT)
    assert (a.action.abs() <= 1).all() and (a.mean.abs() <= 1).all()
    assert (a.std >= 0.05 - 1e-7).all() and (a.std <= 2.0).all()


def test_exploration_noise_only_outside_eval_mode() -> None:
    m, obs, noise = model(), torch.randn(OBS), draw(4)
    ev = run(m, obs, noise, eval_mode=True)
    noise.explore = noise.explore * 0 + 100.0  # large noise: the action saturates at the box edge
    ev2 = run(m, obs, noise, eval_mode=True)
    tr = run(m, obs, noise, eval_mode=False)
    assert torch.equal(ev.action, ev2.action)
    assert torch.equal(tr.action, torch.ones(ACT))


def test_warm_start_and_elite_choice_matter() -> None:
    m, obs, noise = model(), torch.randn(OBS), draw(5)
    cold = run(m, obs, noise)
    warm = run(m, obs, noise, prev_mean=torch.full((H, ACT), 0.9))
    assert not torch.equal(cold.mean, warm.mean)
    noise_hi = draw(5)
    noise_hi.elite_u = torch.tensor(0.999999)
    noise_lo = draw(5)
    noise_lo.elite_u = torch.tensor(0.0)
    assert not torch.equal(run(m, obs, noise_hi, eval_mode=True).action, run(m, obs, noise_lo, eval_mode=True).action)


def test_identity_transform_equals_no_augmentation() -> None:
    m, obs, noise = model(), torch.randn(OBS), draw(6)
    plain = run(m, obs, noise)
    aug = run(m, obs, noise, act_transforms=torch.eye(ACT)[None])
    assert torch.allclose(plain.action, aug.action) and torch.allclose(plain.mean, aug.mean)
    # Two transforms: twice the candidates, and a plan that is still in the action set.
    flip = torch.stack([torch.eye(ACT), -torch.eye(ACT)])
    two = run(m, obs, draw(6), act_transforms=flip)
    assert (two.action.abs() <= 1).all()


def test_map_actions_transforms_every_action_shaped_entry() -> None:
    n = draw(7)
    rho = torch.tensor([[0.0, -1.0], [1.0, 0.0]])
    t = n.map_actions(rho)
    assert torch.allclose(t.samples, n.samples @ rho.T) and torch.allclose(t.explore, rho @ n.explore)
    assert torch.equal(t.elite_u, n.elite_u)


class Odd(torch.nn.Module):
    """f(-x) = -f(x): bias-free linear layers with tanh."""

    def __init__(self, i: int, o: int) -> None:
        super().__init__()
        self.net = torch.nn.Sequential(torch.nn.Linear(i, 24, bias=False), torch.nn.Tanh(),
                                       torch.nn.Linear(24, o, bias=False))

    def forward(self, *xs: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat(xs, -1))


class Even(Odd):
    """f(-x) = f(x)."""

    def forward(self, *xs: torch.Tensor) -> torch.Tensor:
        x = torch.cat(xs, -1)
        return self.net(x) + self.net(-x)


def test_planner_commutes_with_a_symmetry_of_the_model() -> None:
    """With a model symmetric under g = -I on observations and actions, plan(g s, g noise) = g plan(s, noise)."""
    from types import SimpleNamespace

    from agents.tdmpc.action_space import FieldGeometry

    torch.manual_seed(0)
    comps = {"encoder": Odd(OBS, 8), "dynamics": Odd(8 + ACT, 8), "reward": Even(8 + ACT, 1),
             "q1": Even(8 + ACT, 1), "q2": Even(8 + ACT, 1), "pi": Odd(8, ACT)}
    for geo in (BoxGeometry(ACT), FieldGeometry([SimpleNamespace(name="u", kind="vector", start=0, stop=ACT)])):
        m = TOLD(comps, geo).eval()
        obs, noise = torch.randn(OBS), draw(8)
        rho = -torch.eye(ACT)
        for eval_mode in (True, False):
            p = run(m, obs, noise, eval_mode=eval_mode)
            q = run(m, -obs, noise.map_actions(rho), eval_mode=eval_mode)
            assert torch.allclose(q.action, -p.action, atol=1e-5)
            assert torch.allclose(q.mean, -p.mean, atol=1e-5) and torch.allclose(q.std, p.std, atol=1e-5)
