"""SUMO tests run against real libsumo, with their own network/demand cache (hermetic, rebuilt per session)."""

from __future__ import annotations

import os

import pytest

pytest.importorskip("libsumo")
pytest.importorskip("sumo")


@pytest.fixture(scope="session", autouse=True)
def sumo_cache_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp("sparsead-cache")
    old = os.environ.get("SPARSEAD_CACHE_DIR")
    os.environ["SPARSEAD_CACHE_DIR"] = str(path)
    yield path
    if old is None:
        os.environ.pop("SPARSEAD_CACHE_DIR", None)
    else:
        os.environ["SPARSEAD_CACHE_DIR"] = old
