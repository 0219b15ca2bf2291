"""A fuzz test of the results store: hypothesis damages one file of a finished smoke run (run.json, eval.csv,
train.csv or checkpoint.pt) and status, report, plot and run must each end without a traceback, leave the
other run's results as they were, and either report the damaged run (damaged, or refused: failed in one line)
or still give exactly its original numbers (its evaluations' env steps, episodes and returns).

The damage is what a bad copy, a cut write or a hand edit of the wrong kind does: cut files, garbage bytes,
values of other types, missing keys or columns, out-of-range and non-finite numbers, duplicated rows, and
for the checkpoint wrong tensors (shapes, dtypes, NaN, overlapping views) and bad RNG states. A number
replaced by another number inside its valid range is not detectable by any check, and is not generated
(docs/checkpoints.md says so). ``CASES`` examples per file kind, derandomized (CI sees the same ones).
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path
from typing import Any

import pytest
import torch

hypothesis = pytest.importorskip("hypothesis")  # the dev extra
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from benchmarks import runner, spec  # noqa: E402
from benchmarks.cli import main  # noqa: E402
from benchmarks.store import check_existing  # noqa: E402
from benchmarks.spec import SpecError  # noqa: E402
from benchmarks.store import RunFiles, load, load_runs  # noqa: E402

ENV3D = "GMDP/PointMass3D-1ball-v0"
CASES = 4  # per file kind: 16 in all
KINDS = ("run.json", "eval.csv", "train.csv", "checkpoint.pt")


def _specs() -> list[spec.RunSpec]:
    # log_every: train.csv gets rows (an episode is longer than the run)
    return spec.build_sweep("tdmpc", ENV3D, 2, None, "smoke", 400, 200, 1, sets=["log_every=25"], probe_states=1)


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two finished smoke runs (seeds 0 and 1, evaluations at 200 and 400, probe of one state each)."""
    root = tmp_path_factory.mktemp("fuzz") / "store"
    for rs in _specs():
        assert runner.execute_run(rs, root)["status"] == "done"
    return root


def _numbers(df) -> dict[str, list[tuple[int, int, float]]]:
    return {rid: list(zip(g["env_step"], g["episode"], g["return"])) for rid, g in df.groupby("run_id")}


GARBAGE = st.sampled_from([b"\x00", b"\xff\xfe", b",", b"\n", b'"', b"{", b"]", b"abc", b"1,2,3\n"])
BAD_TEXT = st.sampled_from(["", "abc", "nan", "inf", "-inf", "1e400", "None", '"', "1,2"])
BAD_INT_TEXT = st.sampled_from(["-1", "1.5", "1e9", "-0.5"])
BAD_JSON = st.sampled_from([None, "abc", -1000, 1.5, True, [1], {}, {"a": 1}, 10**9, -1])


def _bad_tensor(t: Any) -> st.SearchStrategy:
    if type(t) is not torch.Tensor:
        return st.sampled_from([torch.zeros(3), torch.zeros(1).expand(1000, 1000)])
    options = [torch.zeros(t.shape[:-1] + (t.shape[-1] + 1,)) if t.ndim else torch.zeros(2),
               t.to(torch.float16) if t.dtype != torch.float16 else t.to(torch.float32),
               torch.zeros(1, dtype=t.dtype).expand(*t.shape) if t.numel() > 1 else torch.zeros(5, dtype=t.dtype)]
    if t.is_floating_point() and t.numel():
        options.append(torch.full_like(t, float("nan")))
    return st.sampled_from(options)


def _leaves(obj: Any, where: tuple = ()) -> list[tuple]:
    if isinstance(obj, dict) and obj:
        return [p for k, v in obj.items() for p in _leaves(v, (*where, k))]
    if isinstance(obj, list) and obj and len(obj) < 50:
        return [p for i, v in enumerate(obj) for p in _leaves(v, (*where, i))]
    return [where]


def _get(obj: Any, path: tuple) -> Any:
    for k in path:
        obj = obj[k]
    return obj


def _set(obj: Any, path: tuple, value: Any, delete: bool = False) -> None:
    node = _get(obj, path[:-1])
    if delete and isinstance(node, dict):
        del node[path[-1]]
    else:
        node[path[-1]] = value


def _damage(data: st.DataObject, kind: str, run: Path) -> None:
    path = run / kind
    raw = path.read_bytes()
    how = data.draw(st.sampled_from(["cut", "garbage", "value"]), label="how")
    if how == "cut":
        path.write_bytes(raw[:data.draw(st.integers(0, len(raw) - 1), label="cut at")])
    elif how == "garbage":
        at = data.draw(st.integers(0, len(raw) - 1), label="at")
        n = data.draw(st.integers(1, 16), label="bytes")
        path.write_bytes(raw[:at] + data.draw(GARBAGE, label="garbage") + raw[at + n:])
    elif kind == "run.json":
        meta = json.loads(raw)
        where = data.draw(st.sampled_from(sorted(_leaves(meta), key=str)), label="key")
        _set(meta, where, data.draw(BAD_JSON, label="value"), delete=data.draw(st.booleans(), label="delete"))
        path.write_text(json.dumps(meta))
    elif kind.endswith(".csv"):
        lines = raw.decode().splitlines()
        header = lines[0].split(",")
        row = data.draw(st.integers(0, len(lines) - 1), label="row")
        col = data.draw(st.integers(0, len(header) - 1), label="column")
        cells = lines[row].split(",")
        integer = header[col] in ("env_step", "episode") and row > 0
        cells[col] = data.draw(BAD_INT_TEXT | BAD_TEXT if integer else BAD_TEXT, label="cell")
        lines[row] = ",".join(cells)
        if data.draw(st.booleans(), label="duplicate a row"):
            lines.append(lines[-1])
        path.write_text("\n".join(lines) + "\n")
    else:
        ckpt = torch.load(path, weights_only=True)  # the fixture's own file
        where = data.draw(st.sampled_from(sorted(_leaves(ckpt), key=str)), label="entry")
        old = _get(ckpt, where)
        value = data.draw(_bad_tensor(old) if type(old) is torch.Tensor else BAD_JSON | _bad_tensor(old), label="value")
        _set(ckpt, where, value, delete=data.draw(st.booleans(), label="delete"))
        torch.save(ckpt, path)


@pytest.mark.slow
@pytest.mark.parametrize("kind", KINDS)
@settings(max_examples=CASES, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data())
def test_a_damaged_file_is_reported_or_changes_nothing(finished: Path, kind: str, data: st.DataObject) -> None:
    specs = _specs()
    original = _numbers(load(finished))
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "store"
        shutil.copytree(finished, root)
        mutated, other = (root / rs.run_id for rs in specs)
        other_bytes = {p.name: p.read_bytes() for p in other.iterdir() if p.is_file()}
        if kind == "checkpoint.pt":  # a failed attempt: the next run resumes from the checkpoint
            meta = json.loads((mutated / "run.json").read_text())
            (mutated / "run.json").write_text(json.dumps({**meta, "status": "failed"}))
        _damage(data, kind, mutated)
        eval_before = (mutated / "eval.csv").read_bytes()

        # No traceback anywhere: an exception would end the test here.
        assert main(["status", str(root)]) == 0
        assert main(["report", str(root), "--reps", "20"]) == 0
        assert main(["plot", str(root), "--reps", "20", "--out", str(Path(tmp) / "plots")]) == 0
        try:  # the parent's checks of `run` (the worker's are execute_run's)
            check_existing(specs, root)
        except SpecError as e:  # another eval protocol recorded: refused up front, in one line
            assert "\n" not in str(e)
        results = [runner.execute_run(rs, root) for rs in specs]

        assert results[1]["status"] == "skipped"
        assert {p.name: p.read_bytes() for p in other.iterdir() if p.is_file()} == other_bytes
        now = _numbers(load(root))
        assert now.get(other.name) == original[other.name]  # the other run's results, unchanged

        res = results[0]
        state = load_runs(root).set_index("run_id").loc[mutated.name, "status"]
        if res["status"] in ("damaged", "failed"):  # reported (refused: failed, in one line)
            assert res["error"] and "\n" not in res["error"]
            assert state in ("damaged", "failed")
            assert (mutated / "eval.csv").read_bytes() == eval_before  # nothing dropped or rewritten
        else:
            assert res["status"] in ("done", "skipped"), res
            assert now.get(mutated.name) == original[mutated.name]  # exactly its original numbers
            RunFiles(mutated).check()
