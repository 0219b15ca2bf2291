"""Checkpoints are read without running code from them: crafted pickle payloads in the entries of every
agent's checkpoint are refused (one line naming the file and the entry) and never run; layouts are checked."""

from __future__ import annotations

import pickle
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import agents
import gmdp_envs  # noqa: F401  (registers the envs)
from agents.checkpoint import CheckpointError, UnreadableCheckpoint, check_plain, write

ENV = "GMDP/PointMass2D-v0"
SMALL = {"tdmpc": {"seed_steps": 20}, "eq-tdmpc": {"seed_steps": 20, "group": "D4"}, "sac": {"learning_starts": 20}}
BUFFER = {"tdmpc": "buffer", "eq-tdmpc": "buffer", "sac": "replay_buffer"}  # the entry the attack used


@pytest.fixture(scope="module", params=sorted(SMALL))
def saved(request, tmp_path_factory) -> tuple[str, dict, int]:
    """(algo, its checkpoint dict, env steps) of an agent trained past seeding (so its buffer is filled)."""
    algo = request.param
    env = gym.make(ENV)
    agent = agents.make(algo, env, preset="smoke", seed=0, **SMALL[algo])
    agent.learn(env, 40)
    path = tmp_path_factory.mktemp(algo) / "ckpt.pt"
    agent.save(path)
    return algo, torch.load(path, weights_only=True), agent.env_steps  # our own file: trusted


def _crafted(ckpt: dict, tmp_path: Path, **entries) -> Path:
    path = tmp_path / "crafted.pt"
    torch.save({**ckpt, **entries}, path)
    return path


def test_a_saved_checkpoint_holds_only_plain_data_and_loads(saved, tmp_path) -> None:
    algo, ckpt, steps = saved
    check_plain(ckpt, "ckpt")
    cls = agents.agent_class(algo)
    assert ckpt["algo"] == algo and set(cls.CHECKPOINT_ENTRIES) <= set(ckpt)
    assert set(ckpt) - set(cls.CHECKPOINT_ENTRIES) <= set(cls.CHECKPOINT_OPTIONAL) and "env" in ckpt
    back = agents.load(_crafted(ckpt, tmp_path), gym.make(ENV))
    assert back.env_steps == steps >= 40


def test_payload_entries_are_refused_and_never_run(saved, tmp_path, payload) -> None:
    algo, ckpt, _ = saved
    marker = payload.path
    entry = BUFFER[algo]
    inner = sorted(ckpt[entry])[0]
    cases = {
        # (crafted entries, entry the error must name)
        "object": ({entry: payload}, f"entry '{entry}' holds a pickled object (io.open)"),
        "nested": ({entry: {**ckpt[entry], inner: [1, payload]}},
                   f"entry '{entry}.{inner}' holds a pickled object (io.open)"),
        "in config": ({"config": {**ckpt["config"], "seed": payload}},
                      "entry 'config.seed' holds a pickled object"),
        "pickled bytes": ({entry: pickle.dumps(payload)}, f"entry '{entry}' holds a bytes object"),
        "bytearray": ({entry: [bytearray(pickle.dumps(payload))]},
                      f"entry '{entry}[0]' holds a bytearray object"),
        "pickle as uint8 tensor": ({entry: torch.frombuffer(bytearray(pickle.dumps(payload)),
                                                            dtype=torch.uint8)},
                                   f"entry '{entry}' is a Tensor, expected dict"),
    }
    for name, (entries, message) in cases.items():
        path = _crafted(ckpt, tmp_path, **entries)
        with pytest.raises(CheckpointError) as err:
            agents.load(path, gym.make(ENV))
        text = str(err.value)
        assert "\n" not in text and text.startswith(f"{path}: ") and message in text, (name, text)
        assert not isinstance(err.value, UnreadableCheckpoint), name  # refused, not damaged: no fallback
        assert not marker.exists(), name
    # Control: the crafted files are live, an unrestricted unpickler does create the file.
    torch.load(_crafted(ckpt, tmp_path, **cases["nested"][0]), weights_only=False)
    assert marker.exists()


def test_a_whole_file_payload_is_refused(tmp_path, payload) -> None:
    marker = payload.path
    path = tmp_path / "evil.pt"
    torch.save(payload, path)
    with pytest.raises(CheckpointError, match=r"evil.pt: refused: it holds pickled objects \(io.open\)"):
        agents.load(path, gym.make(ENV))
    assert not marker.exists()


def test_layout_errors_name_the_file_and_what_is_wrong(saved, tmp_path) -> None:
    algo, ckpt, _ = saved
    fmt = agents.agent_class(algo).CHECKPOINT_FORMAT
    entry = BUFFER[algo]
    env = gym.make(ENV)
    cases = [
        ({"format": fmt + 1}, f"format {fmt + 1} is not the format {fmt}"),
        ({"format": "1"}, "format '1' is not the format"),
        ({"extra": torch.zeros(1)}, "unexpected entries 'extra'"),
        ({"algo": "dqn"}, "its 'algo' entry is 'dqn'; allowed: tdmpc, eq-tdmpc, sac"),
        ({"config": [1, 2]}, "entry 'config' is a list, expected dict"),
        ({entry: {}}, f"cannot restore the {algo} agent from it"),
        ({"rng": {"torch": torch.zeros(3)}}, f"cannot restore the {algo} agent from it"),
        ({"episode": {}}, f"cannot restore the {algo} agent from it"),
    ]
    for entries, message in cases:
        path = _crafted(ckpt, tmp_path, **entries)
        with pytest.raises(CheckpointError, match=message.replace("(", r"\(").replace(")", r"\)")) as err:
            agents.load(path, env)
        assert "\n" not in str(err.value) and str(err.value).startswith(f"{path}: ")
    missing = tmp_path / "missing.pt"
    torch.save({k: v for k, v in ckpt.items() if k != entry}, missing)
    with pytest.raises(CheckpointError, match=f"missing entries '{entry}'"):
        agents.load(missing, env)


def test_damaged_and_foreign_files_are_reported(tmp_path) -> None:
    env = gym.make(ENV)
    path = tmp_path / "a.pt"
    agents.make("tdmpc", env, preset="smoke").save(path)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(path.read_bytes()[:2000])
    # Damaged files are UnreadableCheckpoints (a run may fall back to an earlier checkpoint for them)...
    with pytest.raises(UnreadableCheckpoint, match="truncated.pt: not a readable checkpoint"):
        agents.load(truncated, env)
    text = tmp_path / "text.pt"
    text.write_text("not a checkpoint")
    with pytest.raises(UnreadableCheckpoint, match="text.pt: not a readable checkpoint"):
        agents.load(text, env)
    tensor = tmp_path / "tensor.pt"
    torch.save(torch.zeros(2), tensor)
    with pytest.raises(UnreadableCheckpoint, match="not an agent checkpoint .it holds a Tensor"):
        agents.load(tensor, env)
    # ... refused ones are not.
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(1)}, foreign)
    with pytest.raises(CheckpointError, match="not an agent checkpoint") as err:
        agents.load(foreign, env)
    assert not isinstance(err.value, UnreadableCheckpoint)
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        agents.load(tmp_path / "nope.pt", env)


def test_write_refuses_what_read_would_refuse(tmp_path) -> None:
    path = tmp_path / "x.pt"
    for value, what in [(np.float64(1.0), "numpy.float64 object"), (np.zeros(2), "numpy.ndarray object"),
                        (torch.nn.Parameter(torch.zeros(1)), "torch.nn.parameter.Parameter object"),
                        ({(1, 2): 3}, "dict key of type tuple")]:
        with pytest.raises(CheckpointError, match=f"entry 'a.b' holds a {what}"):
            write({"a": {"b": value}}, path)
        assert not path.exists() and not list(tmp_path.iterdir())
    cycle: list = [torch.zeros(1)]
    cycle.append(cycle)
    check_plain({"a": cycle}, path)  # the unpickler can build such a list: the check terminates
    write({"a": {"b": [1, 2.0, "s", None, True, (torch.zeros(1),)], 3: {}}}, path)
    assert torch.load(path, weights_only=True)["a"]["b"][:5] == [1, 2.0, "s", None, True]


def test_torchs_public_reader_names_the_global_but_not_the_entry(tmp_path, payload) -> None:
    """Why checkpoint.py reads the opcodes itself: torch's public answer has no entry in it, and torch takes no
    stand-in for a blocked module's global. If a torch release names the entry, this fails and the reader can go."""
    path = tmp_path / "a.pt"
    torch.save({"model": {}, "buffer": {"rows": [1, payload]}}, path)
    names = torch.serialization.get_unsafe_globals_in_checkpoint(path)
    assert names == ["io.open"] and not any("buffer" in n or "rows" in n for n in names)
    with pytest.raises(CheckpointError, match=r"entry 'buffer.rows' holds a pickled object \(io.open\)"):
        agents.load(path, gym.make(ENV))
    import os

    blocked = tmp_path / "b.pt"
    torch.save({"buffer": {"rows": _System()}}, blocked)
    stand_in = type("StandIn", (), {"__init__": lambda self, *a: None})
    with torch.serialization.safe_globals([(stand_in, "posix.system")]), pytest.raises(pickle.UnpicklingError,
                                                                                        match="posix is blocked"):
        torch.load(blocked, weights_only=True)
    assert os.name != "posix" or "posix.system" in str(
        pytest.raises(CheckpointError, agents.load, blocked, gym.make(ENV)).value)


class _System:
    def __reduce__(self):
        import os

        return (os.system, ("true",))


ARRAYS = {"tdmpc": ("buffer", "obs"), "eq-tdmpc": ("buffer", "obs"), "sac": ("replay_buffer", "observations")}
LR = {"tdmpc": "lr", "eq-tdmpc": "lr", "sac": "learning_rate"}
COUNTER = {"tdmpc": "env_steps", "eq-tdmpc": "env_steps", "sac": "num_timesteps"}


def _with(ckpt: dict, path: str, value) -> dict:
    """A deep copy of ``ckpt`` with the entry at the dotted ``path`` replaced by ``value``."""
    out = {k: v for k, v in ckpt.items()}
    *head, last = path.split(".")
    node = out
    for k in head:
        node[k] = dict(node[k])
        node = node[k]
    node[last] = value
    return out


def test_loadable_but_wrong_values_are_refused_on_load(saved, tmp_path) -> None:
    """NaN returns, lr = inf, env_steps = 1e9 and a bad RNG state: each refused in one line naming the entry,
    on load (today's main loads all four; the RNG state then fails the first learn() with a raw TypeError)."""
    algo, ckpt, _ = saved
    buf, obs = ARRAYS[algo]
    bad_rng = {**ckpt["episode"]["env_rng_state"], "state": {"state": "x", "inc": 1}}
    rewards = {"buffer": "reward", "replay_buffer": "rewards"}[buf]
    cases = [
        (_with(ckpt, f"{buf}.{rewards}", torch.full_like(ckpt[buf][rewards], float("nan"))),
         f"entry '{buf}.{rewards}' is a tensor holding NaN or infinite values"),
        (_with(ckpt, f"config.{LR[algo]}", float("inf")), f"entry 'config.{LR[algo]}' is inf, not a finite number"),
        (_with(ckpt, f"counters.{COUNTER[algo]}", 10**9), "do not fit"),
        (_with(ckpt, "episode.env_rng_state", bad_rng), "entry 'episode.env_rng_state' is not a PCG64 state"),
    ]
    if algo != "sac":
        cases.append((_with(ckpt, "episode.ep_return", float("nan")), "entry 'episode.ep_return' is nan"))
        cases.append((_with(ckpt, "counters.env_steps", -1000), "'counters.env_steps' is -1000"))
    env = gym.make(ENV)
    for entries, message in cases:
        path = tmp_path / "wrong.pt"
        torch.save(entries, path)
        with pytest.raises(CheckpointError) as err:
            agents.load(path, env)
        text = str(err.value)
        assert text.startswith(f"{path}: ") and message in text and "\n" not in text, (message, text)
        assert not isinstance(err.value, UnreadableCheckpoint)
    agents.load(_crafted(ckpt, tmp_path), env)  # the control: the unchanged entries load


def test_a_tensor_that_views_more_memory_than_it_holds_is_refused(saved, tmp_path) -> None:
    """A stride-0 expanded tensor: a few bytes in the file, 20000 x 20000 floats (1.6 GB) once used."""
    algo, ckpt, _ = saved
    buf, obs = ARRAYS[algo]
    huge = torch.zeros(1).expand(20000, 20000)
    path = _crafted(ckpt, tmp_path, **{buf: {**ckpt[buf], obs: huge}})
    assert path.stat().st_size < 5 * 1024 * 1024
    with pytest.raises(CheckpointError, match=rf"entry '{buf}.{obs}' is a \(20000, 20000\) view of 4 bytes"):
        agents.load(path, gym.make(ENV))
    # Of the right shape it is refused too (today's main fills the buffer from it).
    same = torch.zeros(1).expand(*ckpt[buf][obs].shape)
    with pytest.raises(CheckpointError, match="its elements overlap"):
        agents.load(_crafted(ckpt, tmp_path, **{buf: {**ckpt[buf], obs: same}}), gym.make(ENV))


def test_an_old_format_pickle_with_a_payload_is_refused_not_damaged(saved, tmp_path, payload) -> None:
    """torch's legacy (non-zip) format: refused like the zip format, so a resume never skips it."""
    algo, ckpt, _ = saved
    entry = BUFFER[algo]
    path = tmp_path / "legacy.pt"
    torch.save({**ckpt, entry: payload}, path, _use_new_zipfile_serialization=False)
    with pytest.raises(CheckpointError) as err:
        agents.load(path, gym.make(ENV))
    assert not isinstance(err.value, UnreadableCheckpoint), str(err.value)
    assert str(err.value).startswith(f"{path}: refused: entry '{entry}' holds a pickled object (io.open)")
    assert not payload.path.exists()
    plain = tmp_path / "legacy-plain.pt"  # the control: the legacy format of plain data loads
    torch.save(ckpt, plain, _use_new_zipfile_serialization=False)
    agents.load(plain, gym.make(ENV))
