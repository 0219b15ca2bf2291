"""agents/group_choice.py: choosing an agent's group, and the warning whenever the group is not exact."""

from __future__ import annotations

import warnings

import pytest

from agents.group_choice import default_group, resolve_group


class Symmetry:
    """A stand-in for ``env.unwrapped.symmetry`` (the module reads it duck-typed) whose exact groups are given."""

    def __init__(self, dim: int, exact: set[str]) -> None:
        self.dim, self.exact = dim, exact
        self.exact_group = max(exact, default="C1")

    def is_exact(self, name: str) -> bool:
        return name in self.exact

    def group(self, name: str) -> str:
        if name not in self.available_groups():
            raise ValueError(name)
        return name

    def available_groups(self) -> list[str]:
        return ["C1", "D1", "D2", "D4", "D8"] if self.dim == 2 else ["O", "I"]


@pytest.mark.parametrize("dim, exact, expected", [(2, {"D8", "D4", "D2", "D1"}, "D8"), (2, {"D4", "D2", "D1"}, "D4"),
                                                  (2, {"D1"}, "D1"), (3, {"I", "O"}, "I"), (3, {"O"}, "O")])
def test_auto_picks_the_first_exact_group_without_a_warning(dim: int, exact: set[str], expected: str) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert resolve_group(Symmetry(dim, exact), "auto") == expected
        assert default_group(Symmetry(dim, exact)) == expected


@pytest.mark.parametrize("dim, fallback", [(2, "D4"), (3, "O")])
def test_auto_warns_when_no_candidate_is_exact(dim: int, fallback: str) -> None:
    with pytest.warns(UserWarning, match=f"group {fallback} is not a symmetry of this env"):
        assert resolve_group(Symmetry(dim, set()), "auto") == fallback


def test_a_named_inexact_group_warns_and_an_unknown_one_is_refused() -> None:
    with pytest.warns(UserWarning, match=r"group D8 is not a symmetry of this env \(its exact group is D4\): the D8-equivariant"):
        assert resolve_group(Symmetry(2, {"D4"}), "D8") == "D8"
    with pytest.raises(ValueError, match="unknown group 'X' for this env; available: C1, D1, D2, D4, D8"):
        resolve_group(Symmetry(2, {"D4"}), "X")
