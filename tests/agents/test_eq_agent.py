"""Equivariant TD-MPC as a whole: planner and policy-prior equivariance for every group element, parameter
counts matched per component at presets paper and cpu (equal for both backends), losses going down, EMA
reaching the targets, save/load/continue, fourier checkpoints of other bases refused, group validation,
ablations, backend resolution. Cases with the escnn backend skip where escnn is not installed."""

from __future__ import annotations

import importlib.util
import logging
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import agents
from resume_check import assert_resumed_exactly
import gmdp_envs  # noqa: F401  (registers the envs)

from agents.equivariant.agent import EqTDMPC
from agents.equivariant.escnn_mlp import EscnnMLP
from agents.equivariant.fourier_mlp import FourierMLP
from agents.tdmpc.action_space import BoxGeometry, FieldGeometry
from agents.tdmpc.planner import PlanNoise, num_pi_trajs, plan

needs_escnn = pytest.mark.skipif(importlib.util.find_spec("escnn") is None,
                                 reason="the escnn backend needs escnn (pip install 'gmdp[escnn]')")

ENV_2D, ENV_3D, ENV_REACHER = "GMDP/PointMass2D-v0", "GMDP/PointMass3D-1ball-v0", "GMDP/Reacher-easy-v0"
ENV_GRAVITY = "GMDP/PointMass3D-1ball-gravity-v0"
# rho_A is a signed permutation for D4, O and C4v on the point masses and for every group on the reacher
# (TD-MPC's box geometry), and not for D8 on PointMass2D, I or C8v (field geometry): both planners are covered.
CASES = [(ENV_2D, "D4", "escnn"), (ENV_2D, "D8", "escnn"), (ENV_3D, "O", "escnn"), (ENV_3D, "I", "escnn"),
         (ENV_2D, "D4", "fourier"), (ENV_2D, "D8", "fourier"), (ENV_3D, "O", "fourier"), (ENV_3D, "I", "fourier"),
         (ENV_REACHER, "D8", "fourier"), (ENV_GRAVITY, "C4v", "fourier"), (ENV_GRAVITY, "C8v", "fourier")]
SIGNED_PERMUTATION = {(ENV_2D, "D4"), (ENV_3D, "O"), (ENV_REACHER, "D8"), (ENV_GRAVITY, "C4v")}
IDS = [f"{e.split('/')[1].split('-v')[0]}-{g}-{b}" for e, g, b in CASES]
BACKENDS = [pytest.param("escnn", marks=needs_escnn), "fourier"]
# The same checks on the compiled planner (compile=True: the value estimate under torch.compile); slow, as
# compiling is.
PARAMS = [pytest.param((*c, False), id=i, marks=[needs_escnn] if c[2] == "escnn" else [])
          for c, i in zip(CASES, IDS)] + [
    pytest.param((env, group, "fourier", True), id=f"{env.split('/')[1].split('-v')[0]}-{group}-fourier-compiled",
                 marks=pytest.mark.slow) for env, group in [(ENV_2D, "D4"), (ENV_3D, "O")]]
# Tiny networks and planner: the properties tested do not depend on size.
TINY = dict(enc_dim=16, mlp_dim=24, latent_dim=8, num_samples=24, num_elites=6, iterations=2, horizon=3,
            mixture_coef=0.25, batch_size=16, seed_steps=10, seed_updates=2, std_schedule_steps=50,
            horizon_schedule_steps=50, max_buffer_size=10_000)


def _make(env, group, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # D8 on the D4-exact point mass warns (tested separately)
        return agents.make("eq-tdmpc", env, preset="smoke", seed=0, group=group, **{**TINY, **kw})


def _perturb(agent, scale: float = 0.3) -> None:
    # Reward and Q start at exactly 0 (zero-init): all candidates would tie. Random parameters break ties.
    gen = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for p in agent.model.parameters():
            p.add_(scale * torch.randn(p.shape, generator=gen))
    agent.model.eval()


def _plan(agent, obs, noise, prev_mean=None, eval_mode=True, std_floor=0.1):
    c = agent.config
    return plan(agent.model, obs, noise, horizon=c.horizon, std_floor=std_floor, iterations=c.iterations,
                num_samples=c.num_samples, num_elites=c.num_elites, num_pi=num_pi_trajs(c.mixture_coef, c.num_samples),
                temperature=c.temperature, momentum=c.momentum, min_std=c.min_std, max_std=c.max_std,
                discount=c.discount, noise_clip=c.noise_clip, prev_mean=prev_mean, eval_mode=eval_mode,
                act_transforms=agent._act_transforms(), value_fn=agent._value_fn)


def _noise(agent, seed):
    c = agent.config
    t = agent._act_transforms()
    return PlanNoise.draw(c.iterations, c.horizon, c.num_samples, num_pi_trajs(c.mixture_coef, c.num_samples),
                          agent.act_dim, torch.Generator().manual_seed(seed))


@pytest.fixture(scope="module", params=PARAMS)
def tiny_agent(request):
    env_id, group, backend, compiled = request.param
    env = gym.make(env_id)
    agent = _make(env, group, backend=backend, compile=compiled)
    assert bool(agent.compiled) == compiled
    _perturb(agent)
    obs, _ = env.reset(seed=3)
    agent.signed_permutation = (env_id, group) in SIGNED_PERMUTATION
    yield agent, torch.as_tensor(obs, dtype=torch.float32) * 3.0
    env.close()


def test_planner_equivariant_every_element(tiny_agent):
    """plan(rho_S(g) s, rho_A(g) noise) == rho_A(g) plan(s, noise), eval mode and with exploration noise.

    Per-coordinate std (TD-MPC's, signed permutations): the std is permuted, |rho_A(g)| std. Isotropic std
    per field (the other groups): the std is invariant.
    """
    agent, obs = tiny_agent
    geometry = BoxGeometry if agent.signed_permutation else FieldGeometry
    assert type(agent.geometry) is geometry
    rho_obs, rho_act, _ = agent.representation_matrices()
    prev = torch.randn(agent.config.horizon, agent.act_dim) * 0.3
    for seed, eval_mode, prev_mean in [(0, True, None), (1, False, prev)]:
        noise = _noise(agent, seed)
        ref = _plan(agent, obs, noise, prev_mean, eval_mode, std_floor=1e-3)  # low floor: the std varies
        assert ref.action.abs().max() > 1e-2 and ref.std.std() > 1e-3
        worst = 0.0
        for S, A in zip(rho_obs, rho_act):
            S, A = torch.as_tensor(S, dtype=torch.float32), torch.as_tensor(A, dtype=torch.float32)
            out = _plan(agent, obs @ S.T, noise.map_actions(A), None if prev_mean is None else prev_mean @ A.T,
                        eval_mode, std_floor=1e-3)
            std = ref.std @ A.abs().T if agent.signed_permutation else ref.std
            worst = max(worst, (out.action - A @ ref.action).abs().max().item(),
                        (out.mean - ref.mean @ A.T).abs().max().item(),
                        (out.std - std).abs().max().item())
        print(f"{agent.config.group}: planner worst equivariance error {worst:.2e} over {len(rho_act)} elements")
        assert worst < 1e-4
    if agent.compiled:  # every plan above ran the one compiled value graph (no recompiles)
        assert agent.compile_stats()["value"]["graphs"] == 1


def test_planner_check_has_teeth(tiny_agent):
    """Transforming the state but not the noise changes the plan: the test above is not vacuous.

    Where the std is per coordinate, an element that permutes coordinates also permutes it: expecting an
    invariant std there would fail.
    """
    agent, obs = tiny_agent
    rho_obs, rho_act, _ = agent.representation_matrices()
    noise = _noise(agent, 0)
    ref = _plan(agent, obs, noise)
    k = next(i for i, m in enumerate(rho_act) if not np.allclose(m, np.eye(agent.act_dim)))  # acts on actions
    S, A = (torch.as_tensor(m[k], dtype=torch.float32) for m in (rho_obs, rho_act))
    out = _plan(agent, obs @ S.T, noise)
    assert (out.action - A @ ref.action).abs().max() > 1e-3
    swaps = [i for i, m in enumerate(rho_act) if not np.allclose(np.abs(m), np.eye(agent.act_dim))]
    if agent.signed_permutation and swaps:
        S, A = (torch.as_tensor(m[swaps[0]], dtype=torch.float32) for m in (rho_obs, rho_act))
        ref = _plan(agent, obs, noise, std_floor=1e-3)
        out = _plan(agent, obs @ S.T, noise.map_actions(A), std_floor=1e-3)
        assert (out.std - ref.std).abs().max() > 1e-3


def test_policy_prior_equivariant_every_element(tiny_agent):
    agent, obs = tiny_agent
    rho_obs, rho_act, rho_lat = agent.representation_matrices()
    model = agent.model
    obs_b = torch.stack([obs, -0.5 * obs, obs.flip(0)])
    noise = torch.randn(3, agent.act_dim, generator=torch.Generator().manual_seed(5))
    ref_mu, ref_sample = model.pi(model.h(obs_b)), model.pi(model.h(obs_b), 0.5, noise, 0.3)
    worst = 0.0
    for S, A, L in zip(rho_obs, rho_act, rho_lat):
        S, A, L = (torch.as_tensor(m, dtype=torch.float32) for m in (S, A, L))
        z = model.h(obs_b @ S.T)
        worst = max(worst, (z - model.h(obs_b) @ L.T).abs().max().item(),
                    (model.pi(z) - ref_mu @ A.T).abs().max().item(),
                    (model.pi(z, 0.5, noise @ A.T, 0.3) - ref_sample @ A.T).abs().max().item())
    assert worst < 1e-4


@pytest.mark.parametrize("preset", ["paper", "cpu"])
@pytest.mark.parametrize("env_id,group", [(ENV_2D, "D4"), (ENV_2D, "D8"), (ENV_3D, "O"), (ENV_3D, "I")])
def test_param_counts_within_10_percent(env_id, group, preset):
    """Counting needs no networks: check the plan of the agent at both presets (construction is tested below)."""
    env = gym.make(env_id)
    cfg = agents.config_fields("eq-tdmpc")
    assert "group" in cfg and "g_augment" in cfg
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        comp_plan = EqTDMPC.plan_param_counts(env, preset, group=group, backend="fourier")
    for key, p in comp_plan.items():
        rel = (p["eq_tdmpc"] - p["tdmpc"]) / p["tdmpc"]
        print(f"{preset} {group} {key}: tdmpc {p['tdmpc']} eq {p['eq_tdmpc']} ({rel:+.1%}) {p['hidden_fields']}")
        assert p["equivariant"] and abs(rel) < 0.10


@needs_escnn
@pytest.mark.parametrize("env_id,groups", [(ENV_2D, ["D1", "D2", "D4", "D8"]), (ENV_REACHER, ["D3", "D6", "D8"]),
                                           (ENV_3D, ["O", "I", "Oh"])])
def test_param_counts_equal_for_both_backends(env_id, groups):
    """The numpy-built fourier spaces give exactly escnn's parameter counts, for every group and preset: the
    count functions the width search uses agree on every width it tries (so the plans agree at every preset;
    compared directly at smoke). Not Ih: escnn needs a minute for its regular representation; its counts
    depend on the same sizes, which tests/agents/test_irreps_vs_escnn.py compares for Ih."""
    from agents.equivariant import irreps
    from agents.equivariant.networks import component_count_fn, make_spaces

    env = gym.make(env_id)
    sym = env.unwrapped.symmetry
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for group in groups:
            spaces = [make_spaces(*sym.to_escnn(group), 3), make_spaces(*irreps.from_symmetry(sym, group), 3)]
            widths = [(a,) for a in range(1, 200, 7)] + [(a, b) for a in range(1, 100, 9) for b in range(1, 100, 11)]
            for kind in ("encoder", "dynamics", "invariant", "q", "pi"):
                fns = [component_count_fn(kind, sp) for sp in spaces]
                assert [fns[0](w) for w in widths] == [fns[1](w) for w in widths], (group, kind)
            plans = [EqTDMPC.plan_param_counts(env, "smoke", group=group, backend=b) for b in ("escnn", "fourier")]
            assert plans[0] == plans[1], group


@pytest.mark.parametrize("backend", BACKENDS)
def test_built_counts_match_plan_and_are_logged_at_info(capsys, caplog, backend):
    env = gym.make(ENV_2D)
    with caplog.at_level(logging.INFO, logger="agents.equivariant.agent"):
        agent = agents.make("eq-tdmpc", env, preset="cpu", group="D4", backend=backend)
    (record,) = [r for r in caplog.records if r.name == "agents.equivariant.agent"]
    assert record.levelno == logging.INFO
    out = record.getMessage()
    assert capsys.readouterr() == ("", "")  # logged, not printed
    counts = agent.param_counts()
    for key, p in agent.eq_plan.items():
        assert counts[key] == p["eq_tdmpc"]
        assert abs(counts[key] - p["tdmpc"]) / p["tdmpc"] < 0.10
        assert f"tdmpc {p['tdmpc']:>9,d}" in out
    assert isinstance(agent.geometry, BoxGeometry)  # D4 permutes the box: TD-MPC's own planner geometry
    assert agent.config.group == "D4"


# escnn expands its weights from their bases in every training forward (~2.5 s per update on a loaded
# 2-core machine): its 200 updates are slow.
@pytest.mark.parametrize("backend", [pytest.param("escnn", marks=[needs_escnn, pytest.mark.slow]), "fourier"])
def test_losses_go_down_on_fixed_buffer(backend):
    env = gym.make(ENV_2D)
    agent = _make(env, "D4", backend=backend)
    # A fixed buffer of short episodes started near the target (random starts almost never earn reward).
    rng = np.random.default_rng(0)
    for _ in range(8):
        obs, _ = env.reset(options={"state": np.r_[rng.uniform(-0.03, 0.03, 2), 0.0, 0.0].astype(np.float32)})
        for t in range(30):
            a = rng.uniform(-1, 1, 2).astype(np.float32)
            reward = 0.0
            for _ in range(agent.config.action_repeat):
                next_obs, r, *_ = env.step(a)
                reward += float(r)
            agent.buffer.add(obs, a, reward, next_obs, False, t == 0)
            obs = next_obs
    assert agent.n_updates == 0 and agent.buffer.can_sample()
    assert float(agent.buffer._reward[: agent.buffer.size].std()) > 0.1
    losses = [agent.update() for _ in range(200)]
    summary = {}
    for k in ("consistency_loss", "reward_loss", "value_loss", "total_loss"):
        first = np.mean([m[k] for m in losses[:20]])
        last = np.mean([m[k] for m in losses[-20:]])
        print(f"{k}: first 20 {first:.4g}, last 20 {last:.4g}")
        summary[k] = (first, last)
    # Reward and value errors (the task-driven losses) and the total fall clearly; the latent consistency
    # loss starts near 0 (encoder and dynamics start close) and may rise a little as the latent adapts.
    for k in ("reward_loss", "value_loss", "total_loss"):
        assert summary[k][1] < 0.6 * summary[k][0], k
    assert summary["consistency_loss"][1] < 0.1


@pytest.mark.parametrize("backend", BACKENDS)
def test_ema_changes_targets_in_eval_mode(backend):
    env = gym.make(ENV_3D)
    agent = _make(env, "O", update_freq=1, tau=0.5, backend=backend)
    agent.learn(env, 200)
    target = agent.model_target
    assert not target.training
    z = torch.randn(4, agent.eq_spaces.latent_dim)
    a = torch.randn(4, agent.act_dim)
    before = target.components["dynamics"](z, a).clone()
    n = agent.n_updates
    agent.update()
    assert agent.n_updates == n + 1
    after = target.components["dynamics"](z, a)
    assert (after - before).abs().max() > 1e-4
    # And the eval-mode output is that of the current parameters (no stale escnn cache).
    fresh = target.components["dynamics"]
    fresh.train()
    assert torch.allclose(fresh(z, a), after, atol=1e-6)
    fresh.eval()
    backend_class = EscnnMLP if backend == "escnn" else FourierMLP
    assert any(isinstance(m, backend_class) for m in target.modules())


@pytest.mark.parametrize("backend", BACKENDS)
def test_save_load_continue_identical(tmp_path, backend):
    env = gym.make(ENV_2D)
    agent = _make(env, "D4", log_every=1, backend=backend)
    agent.learn(env, 80)  # 20 agent steps: seeding ends at 10, then plans and updates
    assert agent.n_updates > 0
    agent.save(tmp_path / "ckpt.pt")
    obs = np.asarray(env.unwrapped.np_random.uniform(-0.2, 0.2, size=4), dtype=np.float32)

    logs_a: list[dict] = []
    agent.learn(env, 40, log=logs_a.append)
    act_a = agent.act(obs, eval_mode=True, first_step=True)

    env_b = gym.make(ENV_2D)
    loaded = agents.load(tmp_path / "ckpt.pt", env_b)
    assert isinstance(loaded, EqTDMPC) and loaded.config.group == "D4"
    logs_b: list[dict] = []
    loaded.learn(env_b, 40, log=logs_b.append)
    act_b = loaded.act(obs, eval_mode=True, first_step=True)
    assert_resumed_exactly(agent, loaded, logs_a, logs_b, act_a, act_b)


@pytest.mark.parametrize("group,backend", [pytest.param("C4", "escnn", marks=needs_escnn),  # abelian
                                           ("D4", "fourier")])  # non-abelian
def test_g_augment_planner_equivariant(group, backend):
    """g_augment evaluates every candidate (and its terminal policy noise) under each of the |G| transforms."""
    env = gym.make(ENV_2D)
    agent = _make(env, group, g_augment=True, backend=backend)
    _perturb(agent)
    T = agent._act_transforms()
    order = {"C4": 4, "D4": 8}[group]
    assert T.shape == (order, 2, 2) and torch.equal(T[0], torch.eye(2))
    obs = torch.tensor([0.1, -0.2, 0.3, 0.05])
    rho_obs, rho_act, _ = agent.representation_matrices()
    noise = _noise(agent, 2)
    ref = _plan(agent, obs, noise)
    for S, A in zip(rho_obs, rho_act):
        S, A = torch.as_tensor(S, dtype=torch.float32), torch.as_tensor(A, dtype=torch.float32)
        out = _plan(agent, obs @ S.T, noise.map_actions(A))
        assert (out.action - A @ ref.action).abs().max() < 1e-4


def test_group_validation_and_geometry():
    env2, env3 = gym.make(ENV_2D), gym.make(ENV_3D)
    with pytest.raises(ValueError, match=r"unknown group 'X7'.*available: .*D4"):
        _make(env2, "X7")
    with pytest.raises(ValueError, match=r"unknown group 'D4'.*available: .*Ih"):
        _make(env3, "D4")
    with pytest.raises(ValueError, match="unknown backend 'cuda'; allowed: escnn, fourier"):
        _make(env2, "D4", backend="cuda")
    with pytest.warns(UserWarning, match="approximately"):
        a8 = agents.make("eq-tdmpc", env2, preset="smoke", group="D8", backend="fourier", **TINY)
    assert isinstance(a8.geometry, FieldGeometry)  # 45-degree rotations are not signed permutations
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # exact groups do not warn
        a_i = agents.make("eq-tdmpc", env3, preset="smoke", group="I", backend="fourier", **TINY)
        a_auto = agents.make("eq-tdmpc", env2, preset="smoke", backend="fourier", **TINY)
    assert isinstance(a_i.geometry, FieldGeometry) and a_auto.config.group == "D4"


def test_ablation_plain_components():
    env = gym.make(ENV_3D)
    agent = _make(env, "O", eq_encoder=False, eq_q=False, backend="fourier")
    comps = agent.model.components
    eq = (EscnnMLP, FourierMLP)
    assert not any(isinstance(m, eq) for m in comps["encoder"].modules())
    assert not any(isinstance(m, eq) for m in comps["q1"].modules())
    assert any(isinstance(m, eq) for m in comps["dynamics"].modules())
    lat = agent.eq_spaces.latent_dim
    assert comps["encoder"](torch.zeros(2, agent.obs_dim)).shape == (2, lat)
    assert comps["q2"](torch.zeros(2, lat), torch.zeros(2, agent.act_dim)).shape == (2, 1)
    plain = _make(env, "O", eq_encoder=False, eq_dynamics=False, eq_reward=False, eq_q=False, eq_pi=False,
                  backend="fourier")
    assert plain.model.components["encoder"](torch.zeros(1, plain.obs_dim)).shape == (1, TINY["latent_dim"])


def test_auto_backend_is_fourier_where_supported_and_recorded():
    """auto is the default; it records fourier for groups with real irreps and escnn for C4 (complex type)."""
    env = gym.make(ENV_2D)
    assert agents.make_config("eq-tdmpc").backend == "auto"
    assert _make(env, "D4").config.backend == "fourier"
    assert _make(env, "D4", backend="auto").config.backend == "fourier"
    if importlib.util.find_spec("escnn") is not None:
        assert _make(env, "C4").config.backend == "escnn"


def test_fourier_and_auto_import_no_escnn():
    """backend fourier/auto on groups with real irreps never imports escnn (it need not be installed)."""
    code = ("import sys, warnings, gymnasium as gym, gmdp_envs, agents; warnings.simplefilter('ignore'); "
            "env = gym.make('GMDP/PointMass3D-1ball-v0'); "
            "a = agents.make('eq-tdmpc', env, preset='smoke', group='O', backend='auto', mlp_dim=24, enc_dim=16); "
            "a.learn(env, 120); print(a.config.backend, [m for m in sys.modules if m.split('.')[0] == 'escnn'])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip().splitlines()[-1] == "fourier []"


@needs_escnn
def test_auto_backend_is_escnn_for_complex_irreps():
    env = gym.make(ENV_2D)
    assert _make(env, "C4", backend="auto").config.backend == "escnn"  # C_N has complex-type irreps
    assert _make(env, "D4", backend="escnn").config.backend == "escnn"


def test_escnn_backend_without_escnn_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "escnn", None)  # as if not installed: find_spec -> None, import fails
    env = gym.make(ENV_2D)
    for group, backend in (("D4", "escnn"), ("C4", "auto")):  # auto: C4's complex irreps need escnn
        with pytest.raises(ImportError, match=r"pip install 'gmdp\[escnn\]'") as err:
            _make(env, group, backend=backend)
        assert len(str(err.value).splitlines()) == 1
    assert _make(env, "D4", backend="auto").config.backend == "fourier"


def test_fourier_icosahedral_agent_trains_on_pointmass3d():
    """agents.make("eq-tdmpc", env, group="I", backend="fourier") learns at preset smoke (no escnn needed)."""
    env = gym.make(ENV_3D)
    agent = agents.make("eq-tdmpc", env, preset="smoke", seed=0, group="I", backend="fourier", seed_steps=20,
                         log_every=10)
    before = [p.detach().clone() for p in agent.model.parameters()]
    logs: list[dict] = []
    agent.learn(env, 200, log=logs.append)
    assert agent.n_updates > 20 and agent.config.backend == "fourier"
    assert logs and all(np.isfinite(r["total_loss"]) for r in logs if "total_loss" in r)
    assert any(not torch.equal(a, b) for a, b in zip(before, agent.model.parameters()))
    assert all(isinstance(c.net, FourierMLP) for c in agent.model.components.values())


def test_axial_group_agent_trains_on_the_gravity_env():
    """eq-tdmpc on PointMass3D with gravity: "auto" is C8v (the largest exact axial group the fourier backend
    takes, no warning), the broken O warns, C4 (complex irreps, no escnn bridge for axial groups) is a one-line
    error, and a C8v agent trains at preset smoke."""
    env = gym.make(ENV_GRAVITY)
    with pytest.warns(UserWarning, match=r"group O is not a symmetry of this env \(its exact group is Cinfv\)"):
        agents.make("eq-tdmpc", env, preset="smoke", group="O", **TINY)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the exact axial groups do not warn
        assert agents.make("eq-tdmpc", env, preset="smoke", **TINY).config.group == "C8v"
        agent = agents.make("eq-tdmpc", env, preset="smoke", seed=0, group="C8v", seed_steps=20, log_every=10)
    # C4 goes to escnn, which has no axial 3D groups; without escnn installed that is the one-line error
    no_escnn = importlib.util.find_spec("escnn") is None
    with pytest.raises(ImportError if no_escnn else ValueError,
                       match="needs escnn" if no_escnn else "no axial 3D groups") as err:
        agents.make("eq-tdmpc", env, preset="smoke", group="C4", **TINY)
    assert len(str(err.value).splitlines()) == 1
    assert agent.config.backend == "fourier" and agent.eq_spaces.order == 16
    before = [p.detach().clone() for p in agent.model.parameters()]
    logs: list[dict] = []
    agent.learn(env, 200, log=logs.append)
    assert agent.n_updates > 20 and logs and all(np.isfinite(r["total_loss"]) for r in logs if "total_loss" in r)
    assert any(not torch.equal(a, b) for a, b in zip(before, agent.model.parameters()))


def test_fourier_checkpoint_of_other_bases_is_refused(tmp_path):
    env = gym.make(ENV_2D)
    agent = _make(env, "D4", backend="fourier")
    agent.learn(env, 40)
    agent.save(tmp_path / "ckpt.pt")
    ckpt = torch.load(tmp_path / "ckpt.pt", weights_only=True)
    assert ckpt["fourier_basis"] == 1
    assert agents.load(tmp_path / "ckpt.pt", gym.make(ENV_2D)).n_updates == agent.n_updates
    del ckpt["fourier_basis"]  # as saved before the bases were built with numpy
    torch.save(ckpt, tmp_path / "old.pt")
    with pytest.raises(ValueError, match="fourier weights are in escnn's bases.*retrain"):
        agents.load(tmp_path / "old.pt", gym.make(ENV_2D))


@needs_escnn
def test_making_an_escnn_agent_prints_nothing() -> None:
    """escnn's joblib caches print a line per octahedral irrep they load unless quieted (the escnn bridge
    does). A fresh process, as escnn keeps the groups it built."""
    code = ("import gymnasium as gym, gmdp_envs, agents\n"
            f"agents.make('eq-tdmpc', gym.make({ENV_3D!r}), preset='smoke', group='O', backend='escnn')\n")
    root = Path(__file__).resolve().parents[2]
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=root,
                       env={"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin"}, timeout=300)
    assert r.returncode == 0 and r.stdout == r.stderr == "", r.stderr[-2000:]


def test_signed_permutation_check_rejects_what_is_not_one():
    from agents.equivariant.agent import _is_signed_permutation

    assert _is_signed_permutation(np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]))
    # Entries in {0, +-1} are not enough: a repeated column, an empty row, a shear.
    for bad in ([[1.0, 0.0], [1.0, 0.0]], [[0.0, 0.0], [0.0, 1.0]], [[1.0, 1.0], [0.0, 1.0]], [[0.6, 0.8], [-0.8, 0.6]]):
        assert not _is_signed_permutation(np.array(bad)), bad
