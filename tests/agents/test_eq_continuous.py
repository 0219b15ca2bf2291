"""eq-tdmpc with a continuous group (O3, SO3 on the point masses; O2, SO2 on the reacher), the ``vector``
backend: every component and the whole planner (explicit noise) are equivariant under 64 Haar-random
elements and every element of finite subgroups (O and I in 3D, D8 / C8 in 2D), to float32 rounding; a
plain network and deliberately broken layers fail the same checks; parameter counts within 10% of tdmpc's;
exact save/load/continue; the errors of wrong combinations."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch

import agents
from resume_check import assert_resumed_exactly
import gmdp_envs  # noqa: F401  (registers the envs)
from agents.equivariant import vector_mlp
from agents.equivariant.agent import EqTDMPC
from agents.equivariant.continuous import build_continuous_component, continuous_count_fn
from agents.equivariant.vector_mlp import Layout, VectorMLP
from agents.tdmpc.action_space import FieldGeometry
from agents.tdmpc.planner import PlanNoise, num_pi_trajs, plan

ENV1, ENV2, ENV5, REACHER = ("GMDP/PointMass3D-1ball-v0", "GMDP/PointMass3D-2ball-v0", "GMDP/PointMass3D-5ball-v0",
                             "GMDP/Reacher-easy-v0")
CASES = [(ENV2, "O3"), (ENV1, "SO3"), (REACHER, "O2"), (REACHER, "SO2")]
# Finite subgroups whose every element is checked too.
SUBGROUPS = {"O3": ["O", "I"], "SO3": ["O", "I"], "O2": ["D8"], "SO2": ["C8"]}
N_HAAR = 64
KINDS = ["encoder", "dynamics", "invariant", "q", "pi"]
TINY = dict(enc_dim=16, mlp_dim=24, latent_dim=16, num_samples=24, num_elites=6, iterations=2, horizon=3,
            mixture_coef=0.25, batch_size=16, seed_steps=10, seed_updates=2, std_schedule_steps=50,
            horizon_schedule_steps=50, max_buffer_size=10_000)


def _ids(cases):
    return [f"{e.split('/')[1].split('-v')[0]}-{g}" for e, g in cases]


def _elements(sym, name: str) -> np.ndarray:
    """64 Haar-random elements of ``name`` and every element of its finite subgroups."""
    finite = [sym.group(n).elements for n in SUBGROUPS[name]]
    return np.concatenate([sym.group(name).sample(N_HAAR, np.random.default_rng(0)), *finite])


def _perturb(module: torch.nn.Module, scale: float = 0.3, seed: int = 1) -> None:
    # Reward and Q start at exactly 0 (zero-init) and would be trivially invariant.
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.add_(scale * torch.randn(p.shape, generator=gen))


def _make(env, group, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return agents.make("eq-tdmpc", env, preset="smoke", seed=0, group=group, **{**TINY, **kw})


@pytest.fixture(scope="module", params=CASES, ids=_ids(CASES))
def case(request):
    env_id, group = request.param
    env = gym.make(env_id)
    agent = _make(env, group)
    _perturb(agent.model)
    agent.model.eval()
    sym = env.unwrapped.symmetry
    els = _elements(sym, group)
    mats = [torch.as_tensor(m, dtype=torch.float32) for m in agent.continuous_matrices(els)]
    obs, _ = env.reset(seed=3)
    yield agent, mats, torch.as_tensor(obs, dtype=torch.float32) * 3.0
    env.close()


def _worst(net, kind: str, mats, obs_dim: int, act_dim: int, lat_dim: int) -> tuple[float, float]:
    """Worst |f(g x) - g f(x)| over the elements and the output scale, for a component of ``kind``."""
    gen = torch.Generator().manual_seed(0)
    obs, z, a = (torch.randn(7, n, generator=gen) for n in (obs_dim, lat_dim, act_dim))
    worst, ref = 0.0, None
    with torch.no_grad():
        for S, A, L in zip(*mats):
            if kind == "encoder":
                lhs, ref = net(obs @ S.T), net(obs)
                rhs = ref @ L.T
            elif kind == "dynamics":
                lhs, ref = net(z @ L.T, a @ A.T), net(z, a)
                rhs = ref @ L.T
            elif kind in ("invariant", "q"):
                lhs, ref = net(z @ L.T, a @ A.T), net(z, a)
                rhs = ref
            else:
                lhs, ref = net(z @ L.T), net(z)
                rhs = ref @ A.T
            worst = max(worst, (lhs - rhs).abs().max().item())
    return worst, ref.abs().max().item()


@pytest.mark.parametrize("kind", KINDS)
def test_component_equivariance_haar_and_finite_subgroups(case, kind):
    agent, mats, _ = case
    sp = agent.eq_spaces
    torch.manual_seed(0)
    hidden = [5] if kind == "encoder" else [6, 5]
    net = build_continuous_component(kind, sp, hidden)
    _perturb(net)
    assert sum(p.numel() for p in net.parameters()) == continuous_count_fn(kind, sp)(hidden)
    worst, scale = _worst(net, kind, mats, agent.obs_dim, agent.act_dim, sp.latent_dim)
    print(f"{sp.name} {kind}: worst error {worst:.2e} over {len(mats[0])} elements (output scale {scale:.2e})")
    assert scale > 1e-2, "outputs are ~0: the test would prove nothing"
    assert worst < 1e-4 * max(1.0, scale)


def test_agent_components_equivariant(case):
    """The built agent's own components (widths from the parameter match), perturbed."""
    agent, mats, _ = case
    m = agent.model.components
    for key, kind in [("encoder", "encoder"), ("dynamics", "dynamics"), ("reward", "invariant"), ("q1", "q"),
                      ("q2", "q"), ("pi", "pi")]:
        worst, scale = _worst(m[key], kind, mats, agent.obs_dim, agent.act_dim, agent.eq_spaces.latent_dim)
        assert scale > 1e-2 and worst < 1e-4 * max(1.0, scale), (key, worst, scale)


def test_layouts_match_the_symmetry(case):
    """The networks' view of the flat observation and action transforms exactly as rho_obs / rho_act."""
    agent, mats, _ = case
    sp = agent.eq_spaces
    sym = agent.symmetry
    for g in sym.group(sp.name).sample(8, 2):
        gt = torch.as_tensor(g)
        assert np.allclose(sp.obs.rho(gt).numpy(), sym.rho_obs(g), atol=1e-12)
        assert np.allclose(sp.act.rho(gt).numpy(), sym.rho_act(g), atol=1e-12)
        lat = sp.rho_latent(g)
        assert np.allclose(lat @ lat.T, np.eye(len(lat)), atol=1e-12)


def _plan(agent, obs, noise, prev_mean=None, eval_mode=True, std_floor=1e-3):
    c = agent.config
    return plan(agent.model, obs, noise, horizon=c.horizon, std_floor=std_floor, iterations=c.iterations,
                num_samples=c.num_samples, num_elites=c.num_elites, num_pi=num_pi_trajs(c.mixture_coef, c.num_samples),
                temperature=c.temperature, momentum=c.momentum, min_std=c.min_std, max_std=c.max_std,
                discount=c.discount, noise_clip=c.noise_clip, prev_mean=prev_mean, eval_mode=eval_mode)


def _noise(agent, seed):
    c = agent.config
    return PlanNoise.draw(c.iterations, c.horizon, c.num_samples, num_pi_trajs(c.mixture_coef, c.num_samples),
                          agent.act_dim, torch.Generator().manual_seed(seed))


def test_planner_equivariant_with_explicit_noise(case):
    """plan(rho_S(g) s, rho_A(g) noise) == rho_A(g) plan(s, noise); the radial, isotropic std is invariant."""
    agent, (rho_obs, rho_act, _), obs = case
    assert isinstance(agent.geometry, FieldGeometry)
    prev = torch.randn(agent.config.horizon, agent.act_dim) * 0.3
    for seed, eval_mode, prev_mean in [(0, True, None), (1, False, prev)]:
        noise = _noise(agent, seed)
        ref = _plan(agent, obs, noise, prev_mean, eval_mode)
        assert ref.action.abs().max() > 1e-2 and ref.std.std() > 1e-3
        worst = 0.0
        for S, A in zip(rho_obs, rho_act):
            out = _plan(agent, obs @ S.T, noise.map_actions(A), None if prev_mean is None else prev_mean @ A.T,
                        eval_mode)
            worst = max(worst, (out.action - A @ ref.action).abs().max().item(),
                        (out.mean - ref.mean @ A.T).abs().max().item(), (out.std - ref.std).abs().max().item())
        print(f"{agent.config.group}: planner worst error {worst:.2e} over {len(rho_act)} elements")
        assert worst < 1e-4


def test_planner_check_has_teeth(case):
    """Transforming the state but not the noise changes the plan (the test above is not vacuous)."""
    agent, (rho_obs, rho_act, _), obs = case
    noise = _noise(agent, 0)
    ref = _plan(agent, obs, noise)
    k = int(torch.stack([(A - torch.eye(len(A))).abs().max() for A in rho_act]).argmax())  # far from identity
    if torch.equal(rho_act[k], torch.eye(len(rho_act[k]))):
        # every rho_A is the identity (the reacher's torques are pseudoscalars, fixed by rotations): the test
        # above checks invariance, which has teeth if the plan depends on the state at all
        out = _plan(agent, obs + 0.5 * torch.randn(obs.shape, generator=torch.Generator().manual_seed(0)), noise)
        assert (out.action - ref.action).abs().max() > 1e-3
        return
    out = _plan(agent, obs @ rho_obs[k].T, noise)
    assert (out.action - rho_act[k] @ ref.action).abs().max() > 1e-3


def test_probe_of_the_agent_is_zero_and_tdmpc_is_not(case):
    """gmdp_envs.policy_equivariance with the continuous group: the eq-tdmpc planner ~0, tdmpc's far from it."""
    from gmdp_envs import policy_equivariance

    agent, _, obs = case
    sym = agent.symmetry
    states = np.stack([obs.numpy(), 0.5 * obs.numpy()])
    gap = policy_equivariance(agent.probe_policy(0), sym, agent.config.group, states, noise_frame=True, n_elements=8)
    assert gap.max < 1e-4
    env = gym.make(agent.env_spec_id)
    plain = agents.make("tdmpc", env, preset="smoke", seed=0, **TINY)
    _perturb(plain.model)
    gap = policy_equivariance(plain.probe_policy(0), sym, agent.config.group, states, noise_frame=True, n_elements=8)
    assert gap.max > 1e-2


# --------------------------------------------------------------------------- controls
def test_a_plain_network_fails_the_same_check(case):
    agent, mats, _ = case
    torch.manual_seed(0)
    lin = torch.nn.Sequential(torch.nn.Linear(agent.obs_dim, 12), torch.nn.ELU(),
                              torch.nn.Linear(12, agent.eq_spaces.latent_dim))
    worst, _ = _worst(lin, "encoder", mats, agent.obs_dim, agent.act_dim, agent.eq_spaces.latent_dim)
    assert worst > 1e-2


def _l1_norm(x: torch.Tensor) -> torch.Tensor:
    return x.abs().sum(1)


@pytest.mark.parametrize("broken", ["l1_norm", "coordinate_elu", "no_quarter_turn_pairing"])
def test_a_broken_layer_fails_the_same_check(monkeypatch, broken):
    """Three ways to get the layer wrong, each caught by the Haar-random elements. The L1 "norm" is invariant
    under the cube group's signed permutations: O alone would miss it, I and Haar-random elements catch it."""
    env_id, group = (REACHER, "O2") if broken == "no_quarter_turn_pairing" else (ENV2, "O3")
    env = gym.make(env_id)
    sym = env.unwrapped.symmetry
    agent = _make(env, group)
    sp = agent.eq_spaces
    if broken == "l1_norm":
        monkeypatch.setattr(vector_mlp, "_norm", _l1_norm)
    elif broken == "coordinate_elu":
        orig = vector_mlp.GatedLayer.forward

        def forward(self, s, p, v):
            s2, p2, v2 = orig(self, s, p, v)
            return s2, p2, torch.nn.functional.elu(v2)

        monkeypatch.setattr(vector_mlp.GatedLayer, "forward", forward)
    else:  # a pseudoscalar times a vector (not J v) is a pseudovector: the O(2) path without J
        monkeypatch.setattr(vector_mlp, "_quarter_turn", lambda h: h)
    torch.manual_seed(0)
    net = build_continuous_component("dynamics", sp, [6, 5])
    _perturb(net)
    haar = [torch.as_tensor(m, dtype=torch.float32)
            for m in agent.continuous_matrices(sym.group(group).sample(N_HAAR, np.random.default_rng(0)))]
    worst, _ = _worst(net, "dynamics", haar, agent.obs_dim, agent.act_dim, sp.latent_dim)
    assert worst > 1e-2, broken
    if broken == "l1_norm":
        cube = [torch.as_tensor(m, dtype=torch.float32) for m in agent.continuous_matrices(sym.group("O").elements)]
        assert _worst(net, "dynamics", cube, agent.obs_dim, agent.act_dim, sp.latent_dim)[0] < 1e-4


# --------------------------------------------------------------------------- the agent
@pytest.mark.parametrize("preset", ["paper", "cpu"])
@pytest.mark.parametrize("env_id,group", [(ENV1, "O3"), (ENV2, "O3"), (ENV5, "O3"), (ENV1, "SO3"), (ENV2, "SO3"),
                                          (ENV5, "SO3"), (REACHER, "O2"), (REACHER, "SO2")])
def test_param_counts_within_10_percent(env_id, group, preset):
    env = gym.make(env_id)
    comp_plan = EqTDMPC.plan_param_counts(env, preset, group=group)
    for key, p in comp_plan.items():
        rel = (p["eq_tdmpc"] - p["tdmpc"]) / p["tdmpc"]
        assert p["equivariant"] and abs(rel) < 0.10, (key, p)


def test_built_agent_counts_match_plan_and_resolve_backend():
    env = gym.make(ENV1)
    agent = agents.make("eq-tdmpc", env, preset="cpu", group="O3")
    assert agent.config.backend == "vector" and agent.config.group == "O3"
    counts = agent.param_counts()
    for key, p in agent.eq_plan.items():
        assert counts[key] == p["eq_tdmpc"]
    assert sum(isinstance(m, VectorMLP) for m in agent.model.modules()) == 6


def test_save_load_continue_identical(tmp_path):
    env = gym.make(REACHER)
    agent = _make(env, "O2", log_every=1)
    agent.learn(env, 80)
    assert agent.n_updates > 0
    agent.save(tmp_path / "ckpt.pt")
    obs = env.unwrapped.np_random.uniform(-0.2, 0.2, size=agent.obs_dim).astype(np.float32)
    logs_a: list[dict] = []
    agent.learn(env, 40, log=logs_a.append)
    act_a = agent.act(obs, eval_mode=True, first_step=True)
    env_b = gym.make(REACHER)
    loaded = agents.load(tmp_path / "ckpt.pt", env_b)
    assert isinstance(loaded, EqTDMPC) and loaded.config.group == "O2" and loaded.config.backend == "vector"
    logs_b: list[dict] = []
    loaded.learn(env_b, 40, log=logs_b.append)
    act_b = loaded.act(obs, eval_mode=True, first_step=True)
    assert_resumed_exactly(agent, loaded, logs_a, logs_b, act_a, act_b)


def test_trains_and_ablations():
    env = gym.make(ENV1)
    agent = _make(env, "O3", seed_steps=20)
    before = [p.detach().clone() for p in agent.model.parameters()]
    logs: list[dict] = []
    agent.learn(env, 200, log=logs.append)
    assert agent.n_updates > 20 and all(np.isfinite(r["total_loss"]) for r in logs if "total_loss" in r)
    assert any(not torch.equal(a, b) for a, b in zip(before, agent.model.parameters()))
    abl = _make(env, "O3", eq_encoder=False, eq_q=False)
    comps = abl.model.components
    assert not any(isinstance(m, VectorMLP) for m in comps["encoder"].modules())
    assert any(isinstance(m, VectorMLP) for m in comps["dynamics"].modules())
    lat = abl.eq_spaces.latent_dim
    assert comps["encoder"](torch.zeros(2, abl.obs_dim)).shape == (2, lat)
    abl.learn(env, 80)


def test_wrong_combinations_are_one_line_errors():
    env3, reacher, pm2 = gym.make(ENV1), gym.make(REACHER), gym.make("GMDP/PointMass2D-v0")
    for kw, match in [({"group": "O3", "backend": "fourier"}, "backend 'fourier' is for finite groups.*'vector'"),
                      ({"group": "O", "backend": "vector"}, "backend 'vector' is for the continuous groups"),
                      ({"group": "O3", "g_augment": True}, "g_augment .* O3 is continuous"),
                      ({"group": "O3", "latent_fields": 6}, "latent_dim 16 leaves no scalar")]:
        with pytest.raises(ValueError, match=match) as err:
            _make(env3, **kw)
        assert len(str(err.value).splitlines()) == 1
    with pytest.raises(ValueError, match="unknown group 'O3'"):
        _make(reacher, "O3")
    with pytest.warns(UserWarning, match="not a symmetry of this env"):
        agents.make("eq-tdmpc", pm2, preset="smoke", group="O2", **TINY)
    with pytest.raises(ValueError, match="O3 is a continuous group"):
        agents.make("tdmpc", env3, preset="smoke", augment="O3")
    agent = _make(env3, "O3")
    with pytest.raises(ValueError, match="continuous group: use continuous_matrices"):
        agent.representation_matrices()
    with pytest.raises(ValueError, match="pseudo kinds under O\\(3\\)"):
        Layout.of_fields([gmdp_envs.Field("w", "pseudovector", 0, 3)], 3, False)
