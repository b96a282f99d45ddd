from pathlib import Path

import pytest

from balance_harness.trial.scenario import ScenarioError, from_dict, load, loads, migrate, schema_markdown

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    "name", ["reach_far", "reach_fast", "push_recovery", "romeo_reach", "g1_reach", "g1_push"]
)
def test_shipped_scenarios_load_and_round_trip(name):
    s = load(ROOT / "scenarios" / f"{name}.toml")
    assert s.name == name and s.substeps == 2 and len(s.cells) >= 1
    assert loads(s.to_toml()) == s
    # every controller's table is complete: its schema's every key
    assert all(s.params_of(c) for c in s.controllers if c in ("classic", "robust", "robust_plus"))


def test_control_steps_rounds_the_duration_to_whole_periods():
    # 0.35 s / 0.002 s is 174.99999999999997 in floating point: rounded, not truncated
    assert load(ROOT / "scenarios" / "reach_far.toml", ["duration=0.35"]).control_steps == 175
    assert load(ROOT / "scenarios" / "reach_far.toml", ["duration=0.0051"]).control_steps == 3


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
        (
            {"controllers": ["classic", "mpc"]},
            "controllers[1] = 'mpc': unknown controller 'mpc'; available: classic",
        ),
        ({"controllers": ["classic", "classic"]}, "each controller may appear once"),
        ({"controllers": {"classic": {"cp_margn": 0.01}}}, "unknown key 'controllers.classic.cp_margn'"),
        (
            {"controllers": {"robust": {"bound": "loose"}}},
            "controllers.robust.bound = 'loose': allowed values",
        ),
        ({"controllers": {"classic": {"bound": "exact"}}}, "unknown key 'controllers.classic.bound'"),
        ({"controllers": ["no_such_module_xyz:make"]}, "cannot import module 'no_such_module_xyz'"),
        (
            {"controllers": ["balance_harness.trial.scenario:nothing"]},
            "module 'balance_harness.trial.scenario' has no 'nothing'",
        ),
        ({"controllers": ["balance_harness.trial.scenario:DEFAULT_CONTROLLERS"]}, "not a controller factory"),
        ({"task": {"target_offset": [0.1, 0.2]}}, "expected exactly 3 values"),
        ({"task": {"hand": "middle"}}, "task.hand = 'middle': robot 'talos' has no hand or link 'middle'"),
        ({"disturbance": [{"body": "torso_3_link"}]}, "disturbance[0].body = 'torso_3_link': not a link"),
        ({"disturbance": [{"direction": [0.0, 0.0, 0.0]}]}, "disturbance[0].direction"),
        ({"disturbance": [{"force": -5.0}]}, "disturbance[0].force = -5.0 is out of range"),
        ({"disturbance": {"force": 5.0}}, "expected [[disturbance]] tables"),
        ({"control_period": 0.0015}, "whole multiple of sim.timestep"),
        ({"robot": "hrp2"}, "known robots are g1, romeo, talos"),
        ({"sim": 3}, "expected a table [sim]"),
    ],
)
def test_bad_fields_are_named_with_value_and_allowed(data, msg):
    with pytest.raises(ScenarioError) as exc:
        from_dict(data)
    assert msg in str(exc.value)


def test_first_layout_goes_into_the_tsid_tables():
    old = {
        "controllers": ["classic", "robust"],
        "task": {"kp_reach": 5.0, "kp_posture": 50.0, "w_force": 1e-4},
        "balance": {"cp_margin": 0.004, "robust_bound": "paper", "qp_solver": "daqp"},
    }
    s = from_dict(old)
    assert s.task.kp_reach == 5.0
    for c in ("classic", "robust"):
        p = s.params_of(c)
        got = (p["kp_posture"], p["w_force"], p["cp_margin"], p["solver"]["name"])
        assert got == (50.0, 1e-4, 0.004, "daqp")
    assert s.params_of("robust")["bound"] == "paper" and "bound" not in s.params_of("classic")
    assert from_dict(migrate(old)) == s == loads(s.to_toml())
    with pytest.raises(
        ScenarioError, match="balance.cp_margin = 0.004 and controllers.classic.cp_margin = 0.01"
    ):
        from_dict({"controllers": {"classic": {"cp_margin": 0.01}}, "balance": {"cp_margin": 0.004}})


def test_the_committed_results_scenarios_load():
    for test in ("reach_far", "reach_fast"):
        s = load(ROOT / "docs" / "results" / "reproduce-100" / test / "scenario.toml")
        assert s.controllers == ["classic", "robust"] and s.params_of("classic")["cp_margin"] == 0.005


def test_set_overrides_with_the_same_checks(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('name = "x"\ncontrollers = ["classic", "robust"]\n[task]\nkp_reach = 5.0\n')
    s = load(
        p,
        ["duration=1.0", "task.kp_reach=200", "controllers.robust.cp_discretization=exact", "task.hand=left"],
    )
    assert s.duration == 1.0 and s.task.kp_reach == 200.0 and s.task.hand == "left"
    assert (
        s.params_of("robust")["cp_discretization"] == "exact"
        and s.params_of("classic")["cp_discretization"] == "paper"
    )
    s = load(p, ["balance.cp_margin=0.003"])  # the first layout's key, for both TSID controllers
    assert s.params_of("classic")["cp_margin"] == s.params_of("robust")["cp_margin"] == 0.003
    with pytest.raises(ScenarioError, match="task.kp_reach = -3.0 is out of range"):
        load(p, ["task.kp_reach=-3"])
    with pytest.raises(ScenarioError, match="unknown table 'tsak'"):
        load(p, ["tsak.kp_reach=3"])
    with pytest.raises(ScenarioError, match="expected key=value"):
        load(p, ["duration"])


def test_controllers_override_selects_and_keeps_the_tables(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text("[controllers.classic]\ncp_margin = 0.002\n[controllers.robust]\ncp_margin = 0.003\n")
    s = load(p, ["controllers=['robust_plus', 'classic']"])
    assert s.controllers == ["robust_plus", "classic"]
    assert s.params_of("classic")["cp_margin"] == 0.002 and s.params_of("robust_plus")["cp_margin"] == 0.0


def test_a_table_of_an_unlisted_controller_adds_it_and_says_so(tmp_path, capsys):
    p = tmp_path / "s.toml"
    p.write_text("[controllers.classic]\ncp_margin = 0.005\n[controllers.robust]\n")
    s = load(p, ["controllers.robust_plus.cp_margin=0.01", "controllers.robust_plus.cp_horizon=0.01"])
    assert s.controllers == ["classic", "robust", "robust_plus"]
    assert s.params_of("robust_plus")["cp_margin"] == 0.01 and s.params_of("classic")["cp_margin"] == 0.005
    err = capsys.readouterr().err
    assert err == (
        "note: --set controllers.robust_plus.cp_margin: controller 'robust_plus' is not among the scenario's "
        'controllers (classic, robust); added it: controllers = ["classic", "robust", "robust_plus"]\n'
    )
    # a quoted module path, as a lab's controller is named; the note goes where it is told
    notes = []
    from balance_harness.trial.scenario import apply_overrides

    out = apply_overrides({"controllers": ["classic"]}, ['controllers."my.pkg:make".gain=2'], notes.append)
    assert out["controllers"] == {"classic": {}, "my.pkg:make": {"gain": 2}}
    assert notes == [
        "note: --set controllers.\"my.pkg:make\".gain: controller 'my.pkg:make' is not among the scenario's "
        'controllers (classic); added it: controllers = ["classic", "my.pkg:make"]'
    ]
    # selected by a later controllers=[...]: no note; dropped by it: no note either
    for later, names in (
        ('controllers=["robust_plus"]', ["robust_plus"]),
        ('controllers=["robust"]', ["robust"]),
    ):
        s = load(p, ["controllers.robust_plus.cp_margin=0.01", later])
        assert s.controllers == names and capsys.readouterr().err == ""
    assert (
        load(p, ['controllers=["robust_plus"]', "controllers.robust_plus.cp_margin=0.01"]).params_of(
            "robust_plus"
        )["cp_margin"]
        == 0.01
    )
    with pytest.raises(ScenarioError, match="controllers.robust_plus.cp_margin = 0.5 is out of range"):
        load(p, ["controllers.robust_plus.cp_margin=0.5"])
    with pytest.raises(ScenarioError, match="controllers\\[2\\] = 'mpc': unknown controller 'mpc'"):
        load(p, ["controllers.mpc.gain=1"])
    with pytest.raises(ScenarioError, match="the controller's name is empty"):
        load(p, ['controllers."".gain=1'])


def test_the_controller_option_selects_first(tmp_path):
    from balance_harness.trial.scenario import select_controllers

    assert select_controllers(None, ["duration=1"]) == ["duration=1"]
    sets = select_controllers(["robust", "my.pkg:make"], ['controllers."my.pkg:make".gain=2'])
    assert sets == ['controllers=["robust", "my.pkg:make"]', 'controllers."my.pkg:make".gain=2']
    p = tmp_path / "s.toml"
    p.write_text("[controllers.classic]\ncp_margin = 0.002\n[controllers.robust]\ncp_margin = 0.003\n")
    s = load(p, select_controllers(["robust", "classic"], ["controllers.classic.cp_margin=0.004"]))
    assert s.controllers == ["robust", "classic"]
    assert s.params_of("robust")["cp_margin"] == 0.003 and s.params_of("classic")["cp_margin"] == 0.004
    with pytest.raises(ScenarioError, match="--controller classic: given twice"):
        select_controllers(["classic", "classic"], [])
    with pytest.raises(ScenarioError, match='--controller and --set controllers=\\["robust"\\] both choose'):
        select_controllers(["classic"], ['controllers=["robust"]'])


def test_disturbances_parse_and_round_trip(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(
        'controllers = ["classic"]\n[[disturbance]]\nbody = "torso_2_link"\nforce = 150.0\n'
        "direction = [0, 2, 0]\nstart = 0.5\nduration = 0.2\n[[disturbance]]\nforce = 10\n"
    )
    s = load(p, ["disturbance.1.start=2.0"])
    d0, d1 = s.disturbance
    assert (d0.body, d0.force, d0.unit_direction, d0.start, d0.duration) == (
        "torso_2_link",
        150.0,
        (0.0, 1.0, 0.0),
        0.5,
        0.2,
    )
    assert (d1.body, d1.force, d1.start) == ("", 10.0, 2.0)
    assert loads(s.to_toml()) == s
    with pytest.raises(ScenarioError, match="has 2 \\[\\[disturbance\\]\\] table"):
        load(p, ["disturbance.2.force=1"])


def test_unresolved_controllers_keep_their_tables():
    text = '[controllers."not_importable_here:make"]\ngain = 3.0\n'
    with pytest.raises(ScenarioError, match="cannot import module"):
        loads(text)
    s = loads(text, resolve_controllers=False)
    assert s.controllers == ["not_importable_here:make"] and s.params_of("not_importable_here:make") == {
        "gain": 3.0
    }
    assert loads(s.to_toml(), resolve_controllers=False) == s


def test_unreadable_and_invalid_files(tmp_path):
    with pytest.raises(ScenarioError, match="cannot read scenario"):
        load(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("duration = = 1")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load(bad)


def test_a_file_that_is_not_utf8_is_named_with_the_byte_offset(tmp_path):
    bad = tmp_path / "latin1.toml"
    bad.write_bytes('name = "x"\n# caf\u00e9\n'.encode("latin-1"))
    with pytest.raises(ScenarioError) as exc:
        load(bad)
    assert str(exc.value) == (
        f"scenario '{bad}' is not UTF-8 text: byte 0xe9 at offset 16 (line 2): invalid continuation byte; "
        "a TOML file must be UTF-8 (save it as UTF-8)"
    )


@pytest.mark.parametrize("seed", [-1, 2**63, 10**20])
def test_the_base_seed_is_a_63_bit_integer(seed):
    with pytest.raises(
        ScenarioError, match=rf"uncertainty.seed = {seed} is out of range: allowed \[0, {2**63 - 1}\]"
    ):
        loads(f"[uncertainty]\nseed = {seed}\n")
    assert loads(f"[uncertainty]\nseed = {2**63 - 1}\n").uncertainty.seed == 2**63 - 1
    # one range for every seed: the scenario's, the sampler's and the command line's (--seed)
    from balance_harness import errors
    from balance_harness.models import inertial

    assert errors.SEED_MAX == inertial.SEED_MAX == 2**63 - 1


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
