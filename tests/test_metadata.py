"""A trial log's metadata: the documented field, channel and record names; the package versions."""

from __future__ import annotations

from pathlib import Path

import mujoco
import pytest

from balance_harness.logs.metadata import (
    FORMAT,
    FORMAT_V1,
    FORMAT_V2,
    MD_LAYOUT,
    MD_RECORDER,
    MD_RESULT,
    MD_TRIAL,
    MD_VERSIONS,
    TOPIC_STEP,
    TOPIC_STEPS,
    TRIAL_KEYS,
    distribution_version,
    package_versions,
)
from balance_harness.logs.proto.step import STEP_FIELDS

DOCS = Path(__file__).resolve().parents[1] / "docs" / "log-format.md"


def test_docs_name_every_field_and_metadata_key() -> None:
    text = DOCS.read_text()
    for f in STEP_FIELDS:
        assert f"`{f.name}`" in text, f.name
    for word in (
        TOPIC_STEP,
        TOPIC_STEPS,
        MD_TRIAL,
        MD_VERSIONS,
        MD_LAYOUT,
        MD_RESULT,
        MD_RECORDER,
        FORMAT,
        FORMAT_V1,
        FORMAT_V2,
        *TRIAL_KEYS,
    ):
        assert f"`{word}`" in text, word
    for att in ("true_robot.xml", "errors.json"):
        assert att in text


def test_package_versions_are_the_installed_ones_read_once(monkeypatch: pytest.MonkeyPatch) -> None:
    import importlib.metadata

    assert distribution_version("mujoco") == importlib.metadata.version("mujoco") == mujoco.__version__
    assert distribution_version("no-such-distribution-here") == "not installed"
    versions = package_versions()

    def unreadable(name: str) -> str:
        raise AssertionError(f"the metadata of {name} was read again")

    monkeypatch.setattr(importlib.metadata, "version", unreadable)
    assert package_versions() == versions  # a log's creation reads no metadata file once they are known
