"""Eye models as data: every packaged model loads, and each kind of bad file is refused
with an error naming the file, the key and the value."""

import math
import tomllib

import pytest

from retinacl import eye
from retinacl.eye import ModelError
from retinacl.resources import eye_models_dir

NAVARRO = eye_models_dir() / "navarro.toml"


def write_variant(tmp_path, edit, name="bad.toml"):
    """Navarro's file with `edit(data)` applied, written back as TOML by a tiny writer."""
    data = tomllib.loads(NAVARRO.read_text())
    edit(data)
    path = tmp_path / name
    path.write_text(_to_toml(data))
    return path


def _value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float) and math.isinf(v):
        return "inf" if v > 0 else "-inf"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + " }"
    return repr(v)


def _to_toml(data):
    lines = []
    for key, table in data.items():
        if key == "surface":
            for s in table:
                lines.append("[[surface]]")
                lines += [f"{k} = {_value(v)}" for k, v in s.items()]
        elif key == "accommodation":
            lines.append("[accommodation]")
            lines += [f"{k} = {_value(v)}" for k, v in table.items() if k != "surface"]
            for sname, laws in table.get("surface", {}).items():
                lines.append(f"[accommodation.surface.{sname}]")
                lines += [f"{k} = {_value(v)}" for k, v in laws.items()]
        elif key == "grin":
            for gname, g in table.items():
                lines.append(f"[grin.{gname}]")
                lines += [f"{k} = {_value(v)}" for k, v in g.items()]
        else:
            lines.append(f"[{key}]")
            lines += [f"{k} = {_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("name", eye.available_models())
def test_every_packaged_model_loads(name):
    model = eye.load(name)
    assert model.axial_length_mm > 20
    assert model.stop.stop
    assert [s.name for s in model.surfaces][:2] == ["cornea_front", "cornea_back"]


def test_round_trip_through_dict():
    model = eye.load("navarro")
    again = eye.from_dict(model.to_dict(), key="navarro")
    assert again.to_dict() == model.to_dict()
    assert again.surface_array().tobytes() == model.surface_array().tobytes()


def test_rewritten_file_loads_identically(tmp_path):
    path = write_variant(tmp_path, lambda d: None, "same.toml")
    assert eye.load(path).surface_array().tobytes() == eye.load("navarro").surface_array().tobytes()


def test_liou_brennan_grin_is_traced_not_replaced():
    model = eye.load("liou_brennan")
    rows = model.surface_array(float64=True)
    names = [s.name for s in model.surfaces]
    for name in ("lens_front", "lens_middle"):       # the two GRIN halves carry their profiles
        row = rows[names.index(name)]
        assert row["grin_steps"] > 0 and row["grin"][0] == model.surfaces[names.index(name)].index
        assert row["grin"][1] != 0 or row["grin"][2] != 0     # a z profile, not a constant index
    assert not any(rows[names.index(n)]["grin_steps"] for n in ("cornea_front", "cornea_back", "lens_back"))


def _expect(tmp_path, edit, *fragments):
    path = write_variant(tmp_path, edit)
    with pytest.raises(ModelError) as info:
        eye.load(path)
    message = str(info.value)
    assert str(path) in message
    for fragment in fragments:
        assert fragment in message, message
    return message


def test_unknown_key(tmp_path):
    _expect(tmp_path, lambda d: d["surface"][0].update(curvature=0.1), "'curvature'", "0.1", "cornea_front")


def test_missing_key(tmp_path):
    _expect(tmp_path, lambda d: d["surface"][1].pop("thickness_mm"), "'thickness_mm'", "cornea_back")


def test_non_positive_index(tmp_path):
    _expect(tmp_path, lambda d: d["surface"][3].update(index=-1.42), "'index'", "-1.42", "lens_front")


def test_zero_index(tmp_path):
    _expect(tmp_path, lambda d: d["surface"][0].update(index=0.0), "'index'", "0.0")


def test_stop_larger_than_its_surface(tmp_path):
    _expect(tmp_path, lambda d: d["surface"][2].update(semi_diameter_mm=5.0), "'semi_diameter_mm'", "5", "pupil",
            "lens_front")


def test_surfaces_that_cross(tmp_path):
    # A lens 1 mm thick with these radii: the back surface passes in front of the front one.
    _expect(tmp_path, lambda d: d["surface"][3].update(thickness_mm=1.0), "cross", "lens_front", "lens_back")


def test_non_numeric_value(tmp_path):
    _expect(tmp_path, lambda d: d["surface"][0].update(radius_mm="7.72"), "'radius_mm'", "'7.72'")


def test_semi_diameter_beyond_conicoid(tmp_path):
    _expect(tmp_path, lambda d: d["surface"][1].update(semi_diameter_mm=7.0), "'semi_diameter_mm'", "7.0")


def test_two_stops(tmp_path):
    def edit(d):
        d["surface"].insert(1, dict(d["surface"][2], name="pupil2", thickness_mm=0.0))
    _expect(tmp_path, edit, "stop")


def test_bad_formula(tmp_path):
    _expect(tmp_path, lambda d: d["accommodation"]["surface"]["lens_front"].update(radius_mm="__import__('os')"),
            "lens_front", "not allowed")


def test_accommodation_range():
    model = eye.load("navarro")
    with pytest.raises(ModelError, match=r"outside the law's range \[0.0, 10.0\]"):
        model.configured(accommodation=12.0)
    with pytest.raises(ModelError, match="outside"):
        model.configured(accommodation=-1.0)
    with pytest.raises(ModelError, match="no accommodation law"):
        eye.load("gullstrand_le_grand").configured(accommodation=2.0)


def test_navarro_accommodation_laws():
    # Navarro, Santamaria & Bescos 1985, Table 4: at A = 4 D, R_lens_front = 10.2 - 1.75 ln 5.
    model = eye.load("navarro").configured(accommodation=4.0)
    by = {s.name: s for s in model.surfaces}
    assert by["lens_front"].radius_mm == pytest.approx(10.2 - 1.75 * math.log(5))
    assert by["lens_front"].conic == pytest.approx(-3.1316 - 0.34 * math.log(5))
    assert by["lens_back"].radius_mm == pytest.approx(-6.0 + 0.2294 * math.log(5))
    assert by["lens_front"].index == pytest.approx(1.42 + 9e-5 * (40 + 16))
    assert model.anterior_chamber_depth_mm == pytest.approx(0.55 + 3.05 - 0.05 * math.log(5))


def test_configured_eyes_share_their_laws_not_their_surfaces():
    """A parsed formula never changes: configured copies share it (formula.Formula.__deepcopy__)
    while each gets its own surfaces, so configuring one leaves the others as they were."""
    import copy

    base = eye.load("navarro")
    a, b = base.configured(accommodation=4.0), base.configured(accommodation=0.0)
    fa = a.accommodation.laws["lens_front"]["radius_mm"]
    assert fa is base.accommodation.laws["lens_front"]["radius_mm"] and copy.deepcopy(fa) is fa
    front = lambda m: {s.name: s for s in m.surfaces}["lens_front"]   # noqa: E731
    assert front(a) is not front(b) and front(a) is not front(base)
    assert front(a).radius_mm == pytest.approx(10.2 - 1.75 * math.log(5)) and front(b).radius_mm == 10.2
    assert front(base).radius_mm == 10.2 and fa(A=4.0) == pytest.approx(front(a).radius_mm)


def test_pupil_override():
    model = eye.load("navarro").configured(pupil_mm=4.0)
    assert model.stop.semi_diameter_mm == 2.0
    with pytest.raises(ModelError):
        eye.load("navarro").configured(pupil_mm=-1.0)
    with pytest.raises(ModelError, match="larger than the semi-diameter"):
        eye.load("navarro").configured(pupil_mm=12.0)


def test_unknown_model_lists_available():
    with pytest.raises(ModelError, match="navarro"):
        eye.load("no_such_eye")


def test_stop_must_be_a_boolean(tmp_path):
    _expect(tmp_path, lambda d: d["surface"][2].update(stop="false"), "'stop'", "'false'")


def test_asphere_terms_must_be_numbers(tmp_path):
    _expect(tmp_path, lambda d: d["surface"][0].update(asphere=[True]), "'asphere'", "True")


def test_decentration_must_be_numbers(tmp_path):
    _expect(tmp_path, lambda d: d["surface"][2].update(decentration_mm=["a", 0.0]), "'decentration_mm'", "'a'")


def test_retina_radius_zero(tmp_path):
    _expect(tmp_path, lambda d: d["retina"].update(radius_mm=0.0), "[retina]", "'radius_mm'")


def test_accommodation_law_breaking_the_eye_names_the_dioptres(tmp_path):
    # A lens that thins to nothing by 10 D: the surfaces cross at some accommodation.
    _expect(tmp_path, lambda d: d["accommodation"]["surface"]["lens_front"].update(thickness_mm="4.0 - 0.4*A"),
            "[accommodation]", "A = ", "cross")


# ------------------------------------------------- catalogue data against its sources
# What eye_models/REFERENCES.md can support for the two unverified wide-angle files: the
# abstracts (Lotmar 1971, Kooijman 1983) and the anatomy every eye must satisfy.

@pytest.mark.parametrize("name", ["lotmar", "kooijman"])
def test_wide_angle_files_keep_le_grands_paraxial_eye(name):
    # Both are the Le Grand full theoretical eye with aspheric surfaces (Lotmar 1971 abstract:
    # "similar to Gullstrand's 4-radius model ... [with] aspherics"): conic and higher-order
    # terms leave the paraxial optics unchanged, so every cardinal point and pupil equals
    # gullstrand_le_grand's (whose 59.94 D test_optics.py pins).
    from retinacl import paraxial

    le_grand = paraxial.analyse(eye.load("gullstrand_le_grand"))
    other = paraxial.analyse(eye.load(name))
    for key in ("power_D", "rear_focal_point_z_mm", "principal_point_z_mm", "rear_nodal_point_z_mm"):
        assert getattr(other, key) == pytest.approx(getattr(le_grand, key), rel=1e-12), key
    assert other.entrance_pupil.diameter_mm == pytest.approx(le_grand.entrance_pupil.diameter_mm, rel=1e-12)
    assert abs(other.defocus_at_retina_mm) < 1e-5


def test_lotmar_back_lens_is_a_paraboloid():
    # Lotmar 1971 abstract: "a second-order parabola was tentatively adopted for the back
    # surface of the lens", i.e. conic -1 in the file's sag convention.
    by = {s.name: s for s in eye.load("lotmar").surfaces}
    assert by["lens_back"].conic == -1.0


@pytest.mark.parametrize("name", [n for n in eye.available_models() if n != "gullstrand_le_grand"])
def test_closed_retina_surrounds_the_crystalline_lens(name):
    # A curved retina is one closed conicoid (ellipsoid or sphere): its far pole, 2R/(1+Q)
    # in front of the retinal vertex, must lie in front of the lens, or the eyeball would cut
    # through the lens. kooijman.toml's former retina (R -10.8, Q +0.27) failed this (far pole
    # at z = 7.19 mm, behind the anterior lens vertex, 3.60 mm) and lost every chief ray
    # beyond ~50 deg; see REFERENCES.md.
    model = eye.load(name)
    r = model.retina
    far_pole_z = model.retina_z + 2.0 * r.radius_mm / (1.0 + r.conic)
    assert far_pole_z < model.anterior_chamber_depth_mm


@pytest.mark.parametrize("field_deg", [53.0, 70.0])
def test_kooijman_chief_ray_reaches_the_peripheral_retina(field_deg):
    # Kooijman 1983 computes the Ganzfeld light distribution "over the whole retina" against
    # visual angle (abstract), so the model must image wide fields; 53 deg is where the
    # former retina lost the chief ray (RETINA_MISS).
    from retinacl import spots

    f = spots.analyse_field(eye.load("kooijman"), field_deg, n_rays=16)
    assert f.chief_z_mm < 16.5 and abs(f.chief_y_mm) > 11.0
