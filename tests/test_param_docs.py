"""The parameter reference is generated from the declarations and kept up to date."""

from __future__ import annotations

import json

from autopilot import param_docs
from autopilot.gcs_link import GCS_PARAMS
from autopilot.modes import MISSION_PARAMS
from autopilot.param_docs import JSON, MARKDOWN, parameter_docs, render_json, render_markdown
from autopilot.tunables import TUNABLES


def test_docs_are_up_to_date() -> None:
    docs = parameter_docs()
    assert MARKDOWN.read_text("utf-8") == render_markdown(docs), (
        "docs/parameters.md is stale: run python -m autopilot.param_docs"
    )
    assert JSON.read_text("utf-8") == render_json(docs), (
        "docs/parameters.json is stale: run python -m autopilot.param_docs"
    )
    assert param_docs.main(["--check"]) == 0


def test_every_parameter_is_documented_once_with_its_metadata() -> None:
    docs = parameter_docs()
    names = [d.spec.name for d in docs]
    assert len(names) == len(set(names)) == len(TUNABLES) + len(MISSION_PARAMS) + len(GCS_PARAMS)
    data = json.loads(JSON.read_text("utf-8"))
    entries = {
        name: e for group, params in data.items() if group != "json" for name, e in params.items()
    }
    assert sorted(entries) == sorted(names)
    for doc in docs:
        entry, spec = entries[doc.spec.name], doc.spec
        assert entry["Description"] and entry["Description"] == spec.description
        assert entry["Range"] == {"low": spec.minimum, "high": spec.maximum}
        assert entry["Default"] == spec.default and entry["Units"] == spec.unit
        assert ("Values" in entry) == (spec.kind == "enum")
        assert f"`{spec.name}`" in MARKDOWN.read_text("utf-8")
    fs_pilot = entries["FS_PILOT_INPUT"]
    assert fs_pilot["Values"] == {"0": "disabled", "1": "warn", "2": "disarm"}
    assert fs_pilot["TOML"] == "failsafes.pilot_input"
    assert entries["LOOP_RATE"]["RebootRequired"] is True
