"""Scene loading and validation: every error names the file and the key."""

import math

import pytest

from tentacle_core.scene import DEFAULT_SCENE_FILE, MU0, SceneError, load_scene, scene_names


def test_default_scene_numbers():
    scene = load_scene()
    assert scene.n_segments == 3 and scene.length_m == pytest.approx(0.042)
    assert scene.bending_stiffness(True) == pytest.approx(5.97e-8, rel=1e-3)
    assert scene.moment_per_length_a_m == pytest.approx(0.107 / MU0 * math.pi * 0.0015**2 / 4)
    assert scene.magneto_elastic_number(0.005) == pytest.approx(22.2, rel=0.01)
    assert scene.gravity_number() == pytest.approx(45, rel=0.02)
    props = scene.section_properties([0.0, 0.007, 0.014])
    assert list(props.segment_index) == [-1, 0, -1]
    assert props.magnetic_moment_a_m[0] == 0.0 and props.magnetic_moment_a_m[1] > 0


def test_single_specimen():
    scene = load_scene("single")
    assert scene.n_segments == 1 and scene.length_m == pytest.approx(0.010)


def _write(tmp_path, text):
    path = tmp_path / "scene.yaml"
    path.write_text(text)
    return path


def _mutated(tmp_path, old, new):
    text = DEFAULT_SCENE_FILE.read_text()
    assert old in text
    return _write(tmp_path, text.replace(old, new, 1))


def test_missing_key_is_named(tmp_path):
    path = _mutated(tmp_path, "length_m: 0.042", "lenght_m: 0.042")
    with pytest.raises(SceneError, match=r"scene\.yaml: missing key 'length_m'"):
        load_scene(path=path)


@pytest.mark.parametrize(
    "old, new, key",
    [
        ("youngs_modulus_pa: 69000.0", "youngs_modulus_pa: -5", "host.youngs_modulus_pa"),
        ("youngs_modulus_pa: 69000.0", "youngs_modulus_pa: soft", "host.youngs_modulus_pa"),
        ("poisson_ratio: 0.5", "poisson_ratio: 0.7", "host.poisson_ratio"),
        ("centres_m: [0.007, 0.021, 0.035]", "centres_m: [0.007, 0.021, 0.041]", "cores.centres_m"),
        ("centres_m: [0.007, 0.021, 0.035]", "centres_m: [0.007, 0.010, 0.035]", "cores.centres_m"),
    ],
)
def test_bad_value_is_named(tmp_path, old, new, key):
    with pytest.raises(SceneError, match=key.replace(".", r"\.")):
        load_scene(path=_mutated(tmp_path, old, new))


def test_malformed_yaml_names_the_file(tmp_path):
    path = _write(tmp_path, "length_m: [0.042\n")
    with pytest.raises(SceneError, match=r"scene\.yaml: malformed YAML"):
        load_scene(path=path)


def test_missing_section_and_file_and_unknown_scene(tmp_path):
    with pytest.raises(SceneError, match="missing section 'single'"):
        load_scene("single", path=_write(tmp_path, "scene: {}\n"))
    with pytest.raises(SceneError, match="cannot read scene file"):
        load_scene(path=tmp_path / "nope.yaml")
    with pytest.raises(SceneError, match="unknown scene"):
        load_scene("octopus")


def test_old_two_section_layout_still_reads(tmp_path):
    text = DEFAULT_SCENE_FILE.read_text()
    body = "".join("  " + line + "\n" for line in text.splitlines())
    single = (DEFAULT_SCENE_FILE.parent / "single.yaml").read_text()
    body_single = "".join("  " + line + "\n" for line in single.splitlines())
    path = _write(tmp_path, "scene:\n" + body + "single:\n" + body_single)
    assert load_scene("tentacle", path).fingerprint() == load_scene("tentacle").fingerprint()
    assert load_scene("single", path).n_segments == 1


def test_scene_by_name_or_file_and_names_listed():
    names = scene_names()
    assert {"tentacle", "single", "paper_strip", "paper_strip_single"} <= set(names)
    by_name = load_scene("paper_strip")
    assert by_name.name == "paper_strip"
    assert load_scene("tentacle", path="paper_strip") == by_name  # a node's scene_file may be a name
    assert load_scene(DEFAULT_SCENE_FILE.parent / "paper_strip.yaml") == by_name
    assert load_scene(str(DEFAULT_SCENE_FILE)).name == "tentacle"


def test_strip_section_is_plane_strain_per_unit_depth():
    """The paper's 2D model: EI per depth = E' t^3 / 12 with E' = E / (1 - nu^2) = 4E/3 at nu = 0.5."""
    round_rod, strip = load_scene("tentacle"), load_scene("paper_strip")
    assert strip.section == "strip" and round_rod.section == "round"
    t, c = strip.host.diameter_m, strip.cores.diameter_m
    e_h, e_c = strip.host.youngs_modulus_pa * 4 / 3, strip.cores.youngs_modulus_pa * 4 / 3
    assert strip.bending_stiffness(False) == pytest.approx(e_h * t**3 / 12)
    assert strip.bending_stiffness(True) == pytest.approx(e_h * (t**3 - c**3) / 12 + e_c * c**3 / 12)
    assert strip.moment_per_length_a_m == pytest.approx(strip.cores.remanence_tesla / MU0 * c)
    heavy = strip.with_changes(gravity_m_per_s2=9.81)
    rho_g = (strip.host.density_kg_per_m3 * (t - c) + strip.cores.density_kg_per_m3 * c) * 9.81
    assert heavy.weight_per_length(True) == pytest.approx(rho_g)
    assert strip.weight_per_length(True) == 0.0  # the paper's model has no gravity
    # the section kind is part of the physics: a strip never shares a cache with the round rod
    as_strip = round_rod.with_changes(section="strip")
    assert as_strip.fingerprint() != round_rod.fingerprint()
    assert as_strip.with_changes(section="round").fingerprint() == round_rod.fingerprint()


def test_bad_section_kind_is_named(tmp_path):
    with pytest.raises(SceneError, match=r"section: expected one of round, strip"):
        load_scene(path=_mutated(tmp_path, "section: round", "section: square"))
