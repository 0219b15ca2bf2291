"""compile=True: the compiled value estimate, targets and losses equal eager ones to float32 rounding (plans
with explicit noise, losses and gradients), read the live parameters, compile a bounded number of graphs,
keep checkpoints plain state dicts and resume exactly; escnn falls back to eager and says so.

Compiling is the cost here (tens of seconds per graph on a loaded 2-core machine): the networks are tiny,
each agent is built once per module, and the tests that compile are marked slow.
"""

from __future__ import annotations

import logging
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from torch._dynamo.utils import counters

import agents
import gmdp_envs  # noqa: F401  (registers the envs)
from agents.tdmpc.planner import PlanNoise, estimate_value, num_pi_trajs, plan
from tests.agents.test_tdmpc_agent import Recorder, continue_training

ENV_2D, ENV_3D = "GMDP/PointMass2D-v0", "GMDP/PointMass3D-1ball-v0"
TINY = dict(enc_dim=16, mlp_dim=24, latent_dim=8, num_samples=24, num_elites=6, iterations=2, horizon=2,
            mixture_coef=0.25, batch_size=16, seed_steps=10, seed_updates=1, std_schedule_steps=20,
            horizon_schedule_steps=20, max_buffer_size=10_000)
CASES = [
    pytest.param(("tdmpc", ENV_2D, {}), id="tdmpc", marks=pytest.mark.slow),
    pytest.param(("eq-tdmpc", ENV_2D, {"group": "D4", "backend": "fourier"}), id="eq-D4-fourier",
                 marks=pytest.mark.slow),
    pytest.param(("eq-tdmpc", ENV_3D, {"group": "O", "backend": "fourier"}), id="eq-O-fourier",
                 marks=pytest.mark.slow),
]


def _make(algo: str, env: gym.Env, **kw):
    if algo == "eq-tdmpc" and kw.get("backend") != "fourier":  # the fourier backend needs no escnn
        pytest.importorskip("escnn")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return agents.make(algo, env, preset="smoke", seed=0, **{**TINY, **kw})


def _plan(agent, obs: torch.Tensor, noise: PlanNoise, value_fn, eval_mode: bool, prev_mean=None):
    c = agent.config
    return plan(agent.model, obs, noise, horizon=c.horizon, std_floor=1e-3, iterations=c.iterations,
                num_samples=c.num_samples, num_elites=c.num_elites, num_pi=num_pi_trajs(c.mixture_coef, c.num_samples),
                temperature=c.temperature, momentum=c.momentum, min_std=c.min_std, max_std=c.max_std,
                discount=c.discount, noise_clip=c.noise_clip, prev_mean=prev_mean, eval_mode=eval_mode,
                act_transforms=agent._act_transforms(), value_fn=value_fn)


def _close(a: torch.Tensor, b: torch.Tensor, what: str) -> None:
    torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5, msg=lambda m: f"{what}: {m}")


@pytest.fixture(scope="module", params=CASES)
def compiled_agent(request):
    """A compiled agent past seeding (its update's graphs compiled), with random non-zero parameters."""
    algo, env_id, kw = request.param
    env = gym.make(env_id)
    agent = _make(algo, env, compile=True, **kw)
    agent.learn(env, agent.config.seed_steps * agent.config.action_repeat)  # one update at the end of seeding
    gen = torch.Generator().manual_seed(1)
    with torch.no_grad():  # reward and Q start at 0 (every candidate would tie): random parameters instead
        for p in agent.model.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=gen))
    obs, _ = env.reset(seed=3)
    yield agent, torch.as_tensor(obs, dtype=torch.float32) * 3.0
    env.close()


def test_compiled_plan_equals_eager(compiled_agent) -> None:
    agent, obs = compiled_agent
    c = agent.config
    assert agent._value_fn is agent.compiled["value"]
    P = num_pi_trajs(c.mixture_coef, c.num_samples)
    prev = torch.randn(c.horizon, agent.act_dim) * 0.3
    for seed, eval_mode, prev_mean in [(0, True, None), (1, False, prev)]:
        noise = PlanNoise.draw(c.iterations, c.horizon, c.num_samples, P, agent.act_dim,
                               torch.Generator().manual_seed(seed))
        ref = _plan(agent, obs, noise, estimate_value, eval_mode, prev_mean)
        out = _plan(agent, obs, noise, agent._value_fn, eval_mode, prev_mean)
        assert ref.std.std() > 1e-3  # the elites differ: the returns decide something
        for name in ("action", "mean", "std"):
            _close(getattr(out, name), getattr(ref, name), name)
    assert agent.compile_stats()["value"]["graphs"] == 1  # one horizon: one graph, reused by every call


def test_compiled_value_reads_live_parameters(compiled_agent) -> None:
    """The graph takes the parameters as inputs (no constants baked in): an in-place update reaches it."""
    agent, obs = compiled_agent
    c, m = agent.config, agent.model
    n = c.num_samples + num_pi_trajs(c.mixture_coef, c.num_samples)
    n *= 1 if agent._act_transforms() is None else agent._act_transforms().shape[0]
    gen = torch.Generator().manual_seed(2)
    a = torch.rand(c.horizon, n, agent.act_dim, generator=gen) * 2 - 1
    noise = torch.randn(n, agent.act_dim, generator=gen)
    args = (c.discount, c.min_std, noise, c.noise_clip)
    with torch.no_grad():  # as in the planner (the graph is specialized on it)
        z = m.h(obs[None]).expand(n, -1)
        before = agent._value_fn(m, z, a, *args)
        _close(before, estimate_value(m, z, a, *args), "value")
        head = next(m.components["reward"].parameters())
        head.add_(0.1)
        after = agent._value_fn(m, z, a, *args)
        _close(after, estimate_value(m, z, a, *args), "value after an update")
        head.sub_(0.1)
    assert (after - before).abs().max() > 1e-3  # the control: the comparison sees a change of this size
    assert agent.compile_stats()["value"]["graphs"] == 1  # the planner's graph (same shapes and strides)


def test_compiled_update_losses_and_gradients_equal_eager(compiled_agent) -> None:
    agent, _ = compiled_agent
    c, A = agent.config, agent.act_dim
    H, B = c.horizon, c.batch_size
    gen = torch.Generator().manual_seed(4)
    batch = agent.buffer.sample(B, gen)
    obs, a, r, next_obs, term, w = (batch[k] for k in ("obs", "action", "reward", "next_obs", "terminated", "weights"))
    td_noise, pi_noise = torch.randn(H, B, A, generator=gen), torch.randn(H + 1, B, A, generator=gen)

    ref_t = agent._targets(next_obs, r, term, td_noise)
    out_t = agent.compiled["targets"](next_obs, r, term, td_noise)
    for name, x, y in zip(("next_z", "td_target"), out_t, ref_t):
        _close(x, y, name)

    params = list(agent.model.parameters())

    def losses_and_grads(fn):
        agent.optim.zero_grad(set_to_none=True)
        agent.model.train()
        out = fn(obs, a, r, *ref_t, w)
        (out["weighted_loss"] / H).backward()
        agent.model.eval()
        return out, [None if p.grad is None else p.grad.clone() for p in params]

    (ref, ref_g), (out, out_g) = losses_and_grads(agent._told_losses), losses_and_grads(agent.compiled["losses"])
    for k in ("consistency_loss", "reward_loss", "value_loss", "priority_loss", "total_loss", "weighted_loss"):
        _close(out[k], ref[k], k)
    for i, (x, y) in enumerate(zip(out_g, ref_g)):
        assert (x is None) == (y is None), f"parameter {i}: gradient present in one path only"
        if y is not None:
            _close(x, y, f"gradient of parameter {i}")
    assert sum(g.abs().sum() for g in ref_g if g is not None) > 0

    zs = torch.stack([z.detach() for z in ref["zs"]])
    pi_params = list(agent.model.components["pi"].parameters())

    def pi_loss_and_grads(fn):
        agent.pi_optim.zero_grad(set_to_none=True)
        agent.model.track_q_grad(False)
        loss = fn(zs, pi_noise)
        loss.backward()
        agent.model.track_q_grad(True)
        return loss, [p.grad.clone() for p in pi_params]

    (ref_l, ref_pg), (out_l, out_pg) = pi_loss_and_grads(agent._pi_loss), pi_loss_and_grads(agent.compiled["pi_loss"])
    _close(out_l, ref_l, "pi_loss")
    for i, (x, y) in enumerate(zip(out_pg, ref_pg)):
        _close(x, y, f"pi gradient {i}")
    agent.optim.zero_grad(set_to_none=True)
    agent.pi_optim.zero_grad(set_to_none=True)
    stats = agent.compile_stats()
    assert all(stats[k]["graphs"] == 1 for k in ("targets", "losses", "pi_loss"))


@pytest.mark.slow
def test_compiled_run_graph_count_plain_checkpoint_and_resume(tmp_path) -> None:
    """Through the whole horizon schedule a run compiles one value graph per horizon and one per update
    function, and dynamo compiles nothing else (no recompiles); the checkpoint is a plain state dict, and
    a loaded compiled agent continues exactly as the original."""
    env = Recorder(gym.make(ENV_2D))
    agent = _make("tdmpc", env, compile=True, log_every=1)
    graphs_before = counters["stats"]["unique_graphs"]
    agent.learn(env, 4 * (agent.config.seed_steps + agent.config.horizon_schedule_steps))
    stats = agent.compile_stats()
    assert agent.horizon_now() == agent.config.horizon == 2
    assert {k: v["graphs"] for k, v in stats.items()} == {"value": 2, "targets": 1, "losses": 1, "pi_loss": 1,
                                                           "total": 5}
    assert counters["stats"]["unique_graphs"] - graphs_before == 5
    assert stats["total"]["seconds"] > 0

    path = tmp_path / "ckpt.pt"
    agent.save(path)
    ckpt = torch.load(path, weights_only=False)
    for key in ("model", "model_target"):
        assert set(ckpt[key]) == set(agent.model.state_dict()) and not any("_orig_mod" in k for k in ckpt[key])
    assert ckpt["config"]["compile"] is True

    acts_a, rows_a = continue_training(agent, ENV_2D, 120)
    loaded = agents.load(path, Recorder(gym.make(ENV_2D)))
    assert loaded.config.compile and loaded._value_fn is loaded.compiled["value"]
    acts_b, rows_b = continue_training(loaded, ENV_2D, 120)
    assert np.array_equal(acts_a, acts_b)
    keys = ["consistency_loss", "reward_loss", "value_loss", "pi_loss", "env_step"]
    assert [[r.get(k) for k in keys] for r in rows_a] == [[r.get(k) for k in keys] for r in rows_b]
    assert loaded.compile_stats()["total"]["graphs"] == 4  # the full horizon only, from the checkpoint on


def test_escnn_backend_runs_eager_and_says_so(caplog) -> None:
    env = gym.make(ENV_2D)
    with caplog.at_level(logging.WARNING, logger="agents.tdmpc.agent"):
        agent = _make("eq-tdmpc", env, compile=True, group="D4", backend="escnn")
    assert agent.compiled == {} and agent.compile_stats() == {} and agent._value_fn is estimate_value
    assert [r.getMessage() for r in caplog.records] == [
        "compile=True: the escnn backend's modules do not compile without graph breaks (use backend='fourier'); "
        "running eager"]
    plain = _make("tdmpc", env)  # compile off: nothing compiled, nothing logged
    assert plain.compiled == {} and plain._value_fn is estimate_value


def test_compile_flag_from_strings() -> None:
    from agents.config import resolve_config
    from agents.tdmpc.config import TDMPCConfig

    assert resolve_config(TDMPCConfig, "smoke", {"compile": "true"}).compile is True
    assert resolve_config(TDMPCConfig, "smoke", {}).compile is False
    with pytest.raises(ValueError, match="compile: expected a bool"):
        resolve_config(TDMPCConfig, "smoke", {"compile": "maybe"})
