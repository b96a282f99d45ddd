from pathlib import Path

import pytest

from harness.scenario import ScenarioError, from_dict, load, loads, schema_markdown

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name", ["reach_far", "reach_fast"])
def test_shipped_scenarios_load_and_round_trip(name):
    s = load(ROOT / "scenarios" / f"{name}.toml")
    assert s.name == name and s.substeps == 2 and len(s.cells) == 6
    assert loads(s.to_toml()) == s


@pytest.mark.parametrize(
    "data,msg",
    [
        ({"durationn": 1.0}, "unknown key 'durationn'"),
        ({"task": {"kp_reachh": 1.0}}, "unknown key 'task.kp_reachh'"),
        ({"duration": "long"}, "duration = 'long': expected a number"),
        ({"uncertainty": {"trials": 2.5}}, "uncertainty.trials = 2.5: expected an integer"),
        ({"duration": -1.0}, "duration = -1.0 is out of range"),
        (
            {"uncertainty": {"mass_error_pct": [10.0, 120.0]}},
            "uncertainty.mass_error_pct[1] = 120.0 is out of range",
        ),
        ({"balance": {"cp_discretization": "euler"}}, "allowed values are 'paper', 'exact'"),
        ({"controllers": ["classic", "mpc"]}, "controllers[1] = 'mpc'"),
        ({"task": {"target_offset": [0.1, 0.2]}}, "expected exactly 3 numbers"),
        ({"control_period": 0.0015}, "whole multiple of sim.timestep"),
        ({"robot": "hrp2"}, "known robots are talos"),
        ({"sim": 3}, "expected a table [sim]"),
    ],
)
def test_bad_fields_are_named_with_value_and_allowed(data, msg):
    with pytest.raises(ScenarioError) as exc:
        from_dict(data)
    assert msg in str(exc.value)


def test_set_overrides_with_the_same_checks(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('name = "x"\n[task]\nkp_reach = 5.0\n')
    s = load(p, ["duration=1.0", "task.kp_reach=200", "balance.cp_discretization=exact"])
    assert s.duration == 1.0 and s.task.kp_reach == 200.0 and s.balance.cp_discretization == "exact"
    with pytest.raises(ScenarioError, match="task.kp_reach = -3.0 is out of range"):
        load(p, ["task.kp_reach=-3"])
    with pytest.raises(ScenarioError, match="unknown table 'tsak'"):
        load(p, ["tsak.kp_reach=3"])
    with pytest.raises(ScenarioError, match="expected key=value"):
        load(p, ["duration"])


def test_unreadable_and_invalid_files(tmp_path):
    with pytest.raises(ScenarioError, match="cannot read scenario"):
        load(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("duration = = 1")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load(bad)


def test_docs_schema_is_current():
    text = (ROOT / "docs" / "scenarios.md").read_text()
    assert schema_markdown() in text


def test_ablation_switches():
    s = from_dict({"rotor_inertia": False, "uncertainty": {"exact_com_links": ["arm_*", "head_*"]}})
    assert s.rotor_inertia is False and s.uncertainty.exact_com_links == ["arm_*", "head_*"]
    assert from_dict({}).rotor_inertia is True and from_dict({}).uncertainty.exact_com_links == []
    with pytest.raises(ScenarioError, match="rotor_inertia = 1: expected true or false"):
        from_dict({"rotor_inertia": 1})
    with pytest.raises(
        ScenarioError, match="exact_com_links: link pattern 'tail_\\*' matches no moving link"
    ):
        from_dict({"uncertainty": {"exact_com_links": ["tail_*"]}})
