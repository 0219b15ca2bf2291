"""The environment contract: spaces, state resets, seeding, bad input, registration."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import gmdp_envs
from gmdp_envs import point_mass_3d, reacher

IDS = gmdp_envs.ENV_IDS


def test_registered_ids() -> None:
    expected = {
        "GMDP/PointMass2D-v0",
        "GMDP/Reacher-easy-v0",
        "GMDP/Reacher-hard-v0",
        "GMDP/PointMass3D-1ball-v0",
        "GMDP/PointMass3D-2ball-v0",
        "GMDP/PointMass3D-3ball-v0",
        "GMDP/PointMass3D-5ball-v0",
        "GMDP/PointMass3D-1ball-small-v0",
        "GMDP/PointMass3D-1ball-gravity-v0",
        "GMDP/PointMass3D-1ball-gravity-mild-v0",
        "GMDP/Reacher-easy-tilted-v0",
    }
    assert set(IDS) == expected
    for env_id in (*IDS, "GMDP/PointMass3D-v0"):
        assert gym.spec(env_id).max_episode_steps == 1000


@pytest.mark.parametrize(
    "env_id,group,obs_dim,act_dim",
    [
        ("GMDP/PointMass2D-v0", "D4", 4, 2),
        ("GMDP/Reacher-easy-v0", "O(2)", 8, 2),
        ("GMDP/Reacher-hard-v0", "O(2)", 8, 2),
        ("GMDP/PointMass3D-1ball-v0", "O(3)", 6, 3),
        ("GMDP/PointMass3D-2ball-v0", "O(3)", 12, 6),
        ("GMDP/PointMass3D-3ball-v0", "O(3)", 18, 9),
        ("GMDP/PointMass3D-5ball-v0", "O(3)", 30, 15),
        ("GMDP/PointMass3D-1ball-small-v0", "O(3)", 6, 3),
        ("GMDP/PointMass3D-1ball-gravity-v0", "Cinfv", 6, 3),
        ("GMDP/PointMass3D-1ball-gravity-mild-v0", "Cinfv", 6, 3),
        ("GMDP/Reacher-easy-tilted-v0", "D1", 8, 2),
    ],
)
def test_spaces_and_symmetry(env_id: str, group: str, obs_dim: int, act_dim: int) -> None:
    env = gym.make(env_id)
    sym = env.unwrapped.symmetry
    assert isinstance(sym, gmdp_envs.GeometricSymmetry)
    assert sym.exact_group == group
    assert (sym.obs_dim, sym.act_dim) == (obs_dim, act_dim)
    assert env.get_wrapper_attr("symmetry") is sym
    obs_space, act_space = env.observation_space, env.action_space
    assert isinstance(obs_space, gym.spaces.Box) and obs_space.dtype == np.float32
    assert obs_space.shape == (obs_dim,)
    assert isinstance(act_space, gym.spaces.Box) and act_space.dtype == np.float32
    assert act_space.shape == (act_dim,)
    assert np.all(act_space.low == -1) and np.all(act_space.high == 1)
    assert env.metadata["render_fps"] == 50 and env.metadata["render_modes"] == ["rgb_array"]
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (obs_dim,) and info == {}
    obs, r, term, trunc, _ = env.step(act_space.sample())
    assert obs.dtype == np.float32 and isinstance(r, float) and 0.0 <= r <= 1.0
    assert not term and not trunc


def test_episode_truncates_after_1000_steps() -> None:
    env = gym.make("GMDP/PointMass3D-1ball-v0")
    env.reset(seed=0)
    a = np.zeros(3, np.float32)
    for t in range(1, 1001):
        _, _, term, trunc, _ = env.step(a)
        assert not term
        assert trunc == (t == 1000)


@pytest.mark.parametrize("env_id", IDS)
def test_state_reset_roundtrip(env_id: str) -> None:
    env = gym.make(env_id).unwrapped
    env.reset(seed=1)
    for _ in range(30):
        obs, *_ = env.step(env.action_space.sample())
    rng_state = env.np_random.bit_generator.state
    again, _ = env.reset(options={"state": obs})
    np.testing.assert_allclose(again, obs, atol=1e-7)
    # A state reset draws nothing from the env RNG (resume = restore RNG + reset to state, any order).
    assert env.np_random.bit_generator.state == rng_state
    # And the continuation from the restored state equals the continuation of the original.
    a = np.full(env.action_space.shape, 0.3)
    env.reset(options={"state": obs})
    o1 = [env.step(a)[0] for _ in range(5)]
    env.reset(options={"state": again})
    o2 = [env.step(a)[0] for _ in range(5)]
    np.testing.assert_allclose(o1, o2, atol=1e-6)


def test_reacher_state_reset_places_arm_and_target() -> None:
    env = gym.make("GMDP/Reacher-easy-v0").unwrapped
    q0, q1 = 0.4, -1.1
    state = np.array([np.cos(q0), np.sin(q0), np.cos(q1), np.sin(q1), 0.03, -0.02, 0.7, -0.2])
    obs, _ = env.reset(options={"state": state})
    np.testing.assert_allclose(env.physics.data.qpos, [q0, q1], atol=1e-12)
    np.testing.assert_allclose(env.physics.data.qvel, [0.7, -0.2])
    np.testing.assert_allclose(env.physics.finger_to_target(), [0.03, -0.02], atol=1e-12)
    np.testing.assert_allclose(obs, state, atol=1e-7)
    # Reward 1 iff the finger overlaps the target (radii 0.05 + 0.01).
    inside = state.copy()
    inside[4:6] = [0.04, 0.0]
    env.reset(options={"state": inside})
    assert env.step(np.zeros(2))[1] == 1.0
    outside = state.copy()
    outside[4:6] = [0.1, 0.0]
    env.reset(options={"state": outside})
    assert env.step(np.zeros(2))[1] == 0.0


def test_reacher_accepts_wrist_slightly_past_its_limit() -> None:
    env = gym.make("GMDP/Reacher-hard-v0").unwrapped
    w = np.deg2rad(168.0)  # 8 deg past the 160 deg limit: reachable through MuJoCo's soft limit
    state = np.array([1.0, 0.0, np.cos(w), np.sin(w), 0.1, 0.1, 0.0, 0.0])
    obs, _ = env.reset(options={"state": state})
    assert np.isclose(np.arctan2(obs[3], obs[2]), w, atol=1e-6)
    for _ in range(20):
        obs, *_ = env.step(np.zeros(2))
    assert np.arctan2(obs[3], obs[2]) < w  # the soft limit pushes it back


def test_point_mass_state_is_position_and_velocity() -> None:
    env = gym.make("GMDP/PointMass2D-v0").unwrapped
    obs, _ = env.reset(options={"state": [0.1, -0.2, 0.3, 0.0]})
    np.testing.assert_allclose(env.physics.data.qpos, [0.1, -0.2], atol=1e-7)
    np.testing.assert_allclose(env.physics.data.qvel, [0.3, 0.0], atol=1e-7)
    pushed, *_ = env.step(np.array([1.0, 0.0]))
    env.reset(options={"state": obs})
    coasting, *_ = env.step(np.array([0.0, 0.0]))
    assert pushed[2] > coasting[2] and pushed[3] == coasting[3]  # the force acts along +x only


@pytest.mark.parametrize("env_id", IDS)
def test_seeding(env_id: str) -> None:
    def episode(seed: int, n: int = 40) -> tuple[np.ndarray, np.ndarray]:
        env = gym.make(env_id)
        env.action_space.seed(123)
        obs, _ = env.reset(seed=seed)
        out, rew = [obs], []
        for _ in range(n):
            o, r, *_ = env.step(env.action_space.sample())
            out.append(o)
            rew.append(r)
        out.append(env.reset()[0])  # the next unseeded reset is also determined by the seed
        return np.array(out), np.array(rew)

    o1, r1 = episode(5)
    o2, r2 = episode(5)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(r1, r2)
    o3, _ = episode(6)
    assert not np.allclose(o1[0], o3[0])
    assert not np.allclose(o1[-1], o1[0])


@pytest.mark.filterwarnings("ignore:.*render_mode='rgbarray'")
@pytest.mark.parametrize("env_id", ["GMDP/PointMass2D-v0", "GMDP/Reacher-easy-v0", "GMDP/PointMass3D-2ball-v0"])
def test_bad_input_raises_value_error(env_id: str) -> None:
    env = gym.make(env_id).unwrapped
    env.reset(seed=0)
    n_obs, n_act = env.observation_space.shape[0], env.action_space.shape[0]
    with pytest.raises(ValueError, match="shape"):
        env.reset(options={"state": np.zeros(n_obs + 1)})
    with pytest.raises(ValueError, match="finite"):
        env.reset(options={"state": np.full(n_obs, np.nan)})
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"stat": np.zeros(n_obs)})
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(n_act + 1))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((1, n_act)))
    for bad in (np.nan, np.inf):
        a = np.zeros(n_act)
        a[0] = bad
        with pytest.raises(ValueError, match="finite"):
            env.step(a)
    with pytest.raises(ValueError, match="render_mode"):
        gym.make(env_id, render_mode="rgbarray")


def test_reacher_rejects_non_unit_angle_pairs() -> None:
    env = gym.make("GMDP/Reacher-easy-v0").unwrapped
    good = np.array([1.0, 0.0, 0.0, 1.0, 0.1, 0.0, 0.0, 0.0])
    env.reset(options={"state": good})
    near = good.copy()
    near[0] = 1.0 + 5e-4  # within 1e-3: float32 rounding of a stored observation is fine
    env.reset(options={"state": near})
    for i, name in ((0, "shoulder"), (2, "wrist")):
        bad = good.copy()
        bad[i : i + 2] *= 1.01
        with pytest.raises(ValueError, match=name):
            env.reset(options={"state": bad})


def test_point_mass_3d_parameters_and_errors() -> None:
    env = gym.make("GMDP/PointMass3D-v0", n_balls=4, target_size=0.025)
    assert env.observation_space.shape == (24,) and env.action_space.shape == (12,)
    assert env.unwrapped.target_size == 0.025
    for kwargs, match in [
        ({"n_balls": 0}, "n_balls"),
        ({"n_balls": 2.5}, "n_balls"),
        ({"target_size": -0.1}, "target_size"),
        ({"target_size": float("nan")}, "target_size"),
        ({"gravity": -1.0}, r"gravity must be in \[0, 100\] m/s\^2"),
        ({"gravity": float("inf"), "max_force": 1e9}, "gravity must be"),
        ({"max_force": 0.0}, "max_force must be a positive force"),
        # the default 0.1 N motors cannot hold a 0.3 kg ball up against g = 1: said, with the fix
        ({"gravity": 1.0}, r"max_force=0.1 N cannot hold a ball against gravity=1: .* 0.3 N .*max_force=6"),
        ({"gravity": 9.81, "max_force": 2.9}, "cannot hold a ball"),
    ]:
        with pytest.raises(ValueError, match=match) as err:
            gym.make("GMDP/PointMass3D-v0", **kwargs)
        assert len(str(err.value).splitlines()) == 1
    env = gym.make("GMDP/PointMass3D-v0", gravity=2.5, max_force=1.0)
    assert env.unwrapped.symmetry.exact_group == "Cinfv" and env.unwrapped.gravity == 2.5
    np.testing.assert_array_equal(env.unwrapped.physics.model.opt.gravity, [0.0, 0.0, -2.5])
    np.testing.assert_array_equal(env.unwrapped.physics.model.actuator_gear[:, 0], 1.0)


@pytest.mark.parametrize("env_id,gravity", [("GMDP/PointMass3D-1ball-gravity-v0", 9.81),
                                            ("GMDP/PointMass3D-1ball-gravity-mild-v0", 1.0)])
def test_point_mass_3d_gravity_ids(env_id: str, gravity: float) -> None:
    """Gravity along -z with 6 N motors: a ball at rest falls at g, and the motors can hold it still."""
    env = gym.make(env_id).unwrapped
    model = env.physics.model
    np.testing.assert_array_equal(model.opt.gravity, [0.0, 0.0, -gravity])
    np.testing.assert_array_equal(model.actuator_gear[:, 0], point_mass_3d.GRAVITY_MAX_FORCE)
    sym = env.symmetry
    assert sym.exact_group == "Cinfv" and not sym.is_exact("O") and not sym.is_exact("I") and sym.is_exact("C8v")
    start = np.zeros(6)
    env.reset(options={"state": start})
    obs = env.step(np.zeros(3))[0]
    assert obs[5] < -0.5 * gravity * 0.02 and np.all(obs[3:5] == 0.0)  # falls along -z only
    hover = point_mass_3d.BALL_MASS * gravity / point_mass_3d.GRAVITY_MAX_FORCE
    env.reset(options={"state": start})
    for _ in range(50):
        obs = env.step(np.array([0.0, 0.0, hover]))[0]
    np.testing.assert_allclose(obs, 0.0, atol=1e-9)  # the weight exactly held: the ball stays at the target


def test_reacher_tilt() -> None:
    """tilt 0 is dm_control's gravity (along the joints' axis); the tilted id has 9.81 sin(10 deg) along -x."""
    level = gym.make("GMDP/Reacher-easy-v0").unwrapped
    np.testing.assert_array_equal(level.physics.model.opt.gravity, [0.0, 0.0, -9.81])
    tilted = gym.make("GMDP/Reacher-easy-tilted-v0").unwrapped
    t = np.deg2rad(10.0)
    np.testing.assert_allclose(tilted.physics.model.opt.gravity, [-9.81 * np.sin(t), 0.0, -9.81 * np.cos(t)])
    assert tilted.tilt == reacher.TILTED_DEGREES == 10.0 and tilted.symmetry.exact_group == "D1" and tilted.symmetry.exact_groups() == ["C1", "D1"]
    # unactuated, the arm swings downhill (towards -x): from pointing along +y, the shoulder angle grows
    state = np.array([0.0, 1.0, 1.0, 0.0, 0.1, 0.0, 0.0, 0.0])
    for env, moves in ((level, False), (tilted, True)):
        env.reset(options={"state": state})
        for _ in range(10):
            obs = env.step(np.zeros(2))[0]
        assert (np.arctan2(obs[1], obs[0]) > np.pi / 2 + 1e-3) == moves
    for bad in (-1.0, 91.0, float("nan")):
        with pytest.raises(ValueError, match=r"tilt must be an angle in degrees in \[0, 90\]"):
            gym.make("GMDP/Reacher-easy-v0", tilt=bad)


def test_point_mass_3d_radial_clip_and_reward() -> None:
    env = gym.make("GMDP/PointMass3D-2ball-v0").unwrapped
    state = np.array([0.01, 0.0, 0.0, 0, 0, 0, 0.0, 0.2, 0.0, 0, 0, 0], np.float64)
    env.reset(options={"state": state})
    a = np.array([1.0, 1.0, 1.0, 0.3, -0.2, 0.1])
    _, r, *_ = env.step(a)
    u = env.physics.data.ctrl.reshape(2, 3)
    np.testing.assert_allclose(u[0], np.ones(3) / np.sqrt(3))  # radially clipped to norm 1
    np.testing.assert_allclose(u[1], a[3:])  # inside the unit ball: untouched
    from dm_control.utils import rewards

    pos = env.physics.data.qpos.reshape(2, 3)
    near = rewards.tolerance(np.linalg.norm(pos, axis=1), bounds=(0, 0.03), margin=0.03)
    ctrl = rewards.tolerance(u, margin=1, value_at_margin=0, sigmoid="quadratic").mean(axis=1)
    expected = np.mean(near * (ctrl + 4) / 5)  # dm_control point_mass reward, per ball, averaged
    assert r == pytest.approx(expected, rel=1e-12)
    assert 0.1 < r < 1.0


def test_point_mass_3d_model_matches_spec() -> None:
    env = gym.make("GMDP/PointMass3D-3ball-v0").unwrapped
    model = env.physics.model
    np.testing.assert_array_equal(model.opt.gravity, 0.0)
    from dm_control.mujoco.wrapper.mjbindings import enums

    assert model.opt.disableflags & enums.mjtDisableBit.mjDSBL_CONTACT
    np.testing.assert_allclose(model.dof_damping, 1.0)
    np.testing.assert_allclose(model.actuator_gear[:, 0], 0.1)
    np.testing.assert_allclose(model.body_mass[1:], 0.3)
    assert not model.jnt_limited.any()
    assert model.opt.timestep == 0.02


def test_point_mass_3d_initial_distribution_is_uniform_in_the_ball() -> None:
    env = gym.make("GMDP/PointMass3D-5ball-v0").unwrapped
    env.reset(seed=0)
    pos = []
    for _ in range(400):
        obs, _ = env.reset()
        s = obs.reshape(5, 2, 3)
        assert np.all(s[:, 1] == 0.0)
        pos.append(s[:, 0])
    pos = np.concatenate(pos)  # 2000 samples
    r = np.linalg.norm(pos, axis=1)
    assert r.max() <= point_mass_3d.INIT_RADIUS + 1e-6
    # Uniform in a ball of radius R: E[r] = 3R/4, E[x] = 0, E[x x^T] = R^2/5 I.
    assert abs(r.mean() - 0.75 * 0.3) < 0.01
    assert np.abs(pos.mean(axis=0)).max() < 0.01
    np.testing.assert_allclose(pos.T @ pos / len(pos), 0.3**2 / 5 * np.eye(3), atol=0.002)


def test_import_does_not_import_torch_or_escnn() -> None:
    code = (
        "import sys, gymnasium as gym, gmdp_envs; e = gym.make('GMDP/PointMass3D-1ball-v0'); e.reset(seed=0);"
        " bad = [m for m in ('torch', 'escnn') if m in sys.modules]; print(bad); sys.exit(1 if bad else 0)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr


@pytest.mark.parametrize("env_id", IDS)
def test_snapshot_resumes_bit_identically(env_id: str) -> None:
    """get_snapshot/set_snapshot carry the float64 simulator state that the float32 observation rounds."""
    rng = np.random.default_rng(0)
    env = gym.make(env_id).unwrapped
    env.reset(seed=3)
    for _ in range(50):
        env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
    snapshot = env.get_snapshot()
    actions = rng.uniform(-1, 1, (100, *env.action_space.shape)).astype(np.float32)
    original = [env.step(a)[:2] for a in actions]
    fresh = gym.make(env_id).unwrapped
    fresh.reset(seed=99)  # a different episode (and target) until the snapshot is set
    fresh.set_snapshot(snapshot)
    resumed = [fresh.step(a)[:2] for a in actions]
    for (o1, r1), (o2, r2) in zip(original, resumed):
        assert np.array_equal(o1, o2) and r1 == r2
    with pytest.raises(ValueError, match="snapshot keys"):
        fresh.set_snapshot({"physics": snapshot["physics"]})
