"""The Python API: the README's example runs as written, and a policy object is run without a registry."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from eval.api import run_suite
from eval.policies import UnknownPolicyError, policy_entry

README = Path(__file__).resolve().parents[2] / "README.md"


def readme_example() -> str:
    text = README.read_text()
    marker = text.index("<!-- README example: run by tests/eval/test_api.py -->")
    return re.search(r"```python\n(.*?)```", text[marker:], re.S).group(1)


def test_the_readme_example_runs_and_returns_the_episode_table(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # its runs/api-example lands here
    namespace: dict = {}
    exec(compile(readme_example(), "README example", "exec"), namespace)
    table = namespace["table"]
    assert set(table.column("policy").to_pylist()) == {"keep-speed", "constant-velocity", "expert"}
    assert table.num_rows == 8 * 3  # smoke's 8 scenarios, seed 0, two policies and the expert reference
    assert set(table.column("status").to_pylist()) == {"ok"}
    assert (tmp_path / "runs" / "api-example" / "summary.json").exists()
    assert "keep-speed" in capsys.readouterr().out  # the printed aggregate
    with pytest.raises(UnknownPolicyError):  # the object is not left registered
        policy_entry("keep-speed")


def test_policy_objects_need_one_worker_and_names_must_be_known(tmp_path):
    class Anon:
        def reset(self, seed):
            pass

        def act(self, observation):
            raise AssertionError("never run")

    with pytest.raises(ValueError, match="workers=1"):
        run_suite("smoke", [Anon()], seeds=[0], out=tmp_path / "a", workers=2)
    with pytest.raises(ValueError, match="unknown policy 'no-such'"):
        run_suite("smoke", ["no-such"], seeds=[0], out=tmp_path / "b", quiet=True)
    with pytest.raises(ValueError, match="is taken"):
        run_suite("smoke", [type("sparsead", (Anon,), {"name": "sparsead"})()], seeds=[0], out=tmp_path / "c")
