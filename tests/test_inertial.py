import json

import numpy as np
import pytest

from balance_harness.models.inertial import (
    InertialErrors,
    InertialErrorsError,
    check_bounds,
    moving_links,
    perturbed_urdf,
)


def test_moving_links_are_root_and_non_fixed_children(nom):
    assert nom.links[0] == "base_link"
    assert len(nom.links) == 1 + nom.na
    assert "left_sole_link" not in nom.links  # attached by a fixed joint


def test_errors_file_round_trips_exactly(nom, tmp_path):
    e = InertialErrors.sample(nom.links, 20.0, 40.0, seed=123)
    p = tmp_path / "e.json"
    e.write(p)
    back = InertialErrors.read(p)
    assert back == e
    assert back.digest() == e.digest()


def test_sampling_is_seeded(nom):
    a = InertialErrors.sample(nom.links, 10, 10, seed=1)
    b = InertialErrors.sample(nom.links, 10, 10, seed=1)
    c = InertialErrors.sample(nom.links, 10, 10, seed=2)
    assert a == b and a != c
    assert InertialErrors.sample(nom.links, 10, 10, seed=2**63 - 1) != a
    for seed in (-1, 2**63):
        with pytest.raises(InertialErrorsError, match=rf"seed {seed} is not allowed: .* \[0, 2\*\*63 - 1\]"):
            InertialErrors.sample(nom.links, 10, 10, seed=seed)


def test_zero_bounds_give_nominal(nom):
    e = InertialErrors.sample(nom.links, 0.0, 0.0, seed=1)
    assert all(le.mass_scale == 1.0 and le.com_offset == (0.0, 0.0, 0.0) for le in e.links.values())


@pytest.mark.parametrize(
    "mass,com", [(-1.0, 0.0), (100.0, 0.0), (150.0, 0.0), (0.0, -5.0), (float("nan"), 0.0)]
)
def test_bad_bounds_rejected(mass, com):
    with pytest.raises(InertialErrorsError):
        check_bounds(mass, com)


def test_unknown_link_and_malformed_files(nom, tmp_path):
    with pytest.raises(InertialErrorsError, match="lacks: nope"):
        InertialErrors.from_dict({"links": {"nope": {"mass_scale": 1.0}}}).validate(nom.links)
    with pytest.raises(InertialErrorsError, match="com_offset"):
        InertialErrors.from_dict({"links": {"base_link": {"com_offset": [0, 1]}}})
    with pytest.raises(InertialErrorsError, match="unknown key"):
        InertialErrors.from_dict({"links": {"base_link": {"masss": 1}}})
    p = tmp_path / "bad.json"
    p.write_text("{not json")
    with pytest.raises(InertialErrorsError, match="not valid JSON"):
        InertialErrors.read(p)
    with pytest.raises(InertialErrorsError, match="cannot read"):
        InertialErrors.read(tmp_path / "missing.json")
    p.write_bytes(b'{"links": {}} \xff')
    with pytest.raises(
        InertialErrorsError, match=r"is not UTF-8 text: byte 0xff at offset 14: invalid start byte"
    ):
        InertialErrors.read(p)
    with pytest.raises(InertialErrorsError, match="mass_scale"):
        InertialErrors.from_dict({"links": {"base_link": {"mass_scale": -1.0}}}).validate(nom.links)


def test_links_left_out_keep_nominal(nom):
    e = InertialErrors.from_dict({"links": {"torso_2_link": {"mass_scale": 1.5, "com_offset": [0.01, 0, 0]}}})
    text = perturbed_urdf(nom.urdf_text, e)
    from balance_harness.models.inertial import parse_urdf_inertials

    a, b = parse_urdf_inertials(nom.urdf_text), parse_urdf_inertials(text)
    for name in a:
        if name == "torso_2_link":
            assert b[name].mass == pytest.approx(1.5 * a[name].mass)
            np.testing.assert_allclose(b[name].com, a[name].com + [0.01, 0, 0])
            np.testing.assert_allclose(b[name].inertia, 1.5 * a[name].inertia)
        else:
            assert b[name].mass == a[name].mass
    assert moving_links(text, "base_link") == nom.links
    json.dumps(e.to_dict())


def test_exact_com_links_keep_every_other_link_s_errors(nom):
    from balance_harness.models.inertial import InertialErrorsError, match_links

    exact = match_links(nom.links, ["arm_*", "head_*"])
    assert exact and all(n.startswith(("arm_", "head_")) for n in exact) and "torso_2_link" not in exact
    a = InertialErrors.sample(nom.links, 20.0, 40.0, seed=5)
    b = InertialErrors.sample(nom.links, 20.0, 40.0, seed=5, exact_com=exact)
    for n in nom.links:
        assert b.links[n].mass_scale == a.links[n].mass_scale
        assert b.links[n].com_offset == ((0.0, 0.0, 0.0) if n in exact else a.links[n].com_offset)
    with pytest.raises(InertialErrorsError, match="'wing_\\*' matches no moving link"):
        match_links(nom.links, ["wing_*"])
