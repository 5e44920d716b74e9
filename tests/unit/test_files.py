"""User files: degrees and decimal minutes, TOML loading, errors with file and line."""

from __future__ import annotations

from typing import Literal

import pytest

from schemas.files import (
    Course,
    FileError,
    MapGeoreference,
    Mission,
    ddm_to_degrees,
    degrees_to_ddm,
    load_file,
    load_mission,
)


@pytest.mark.parametrize(
    ("text", "axis", "expected"),
    [
        ("N 47 36.1234", "lat", 47 + 36.1234 / 60),
        ("S 15 45.8100", "lat", -(15 + 45.81 / 60)),
        ("W 122 19.5", "lon", -(122 + 19.5 / 60)),
        ("122°19.5' W", "lon", -(122 + 19.5 / 60)),
        ("e 0 0.0", "lon", 0.0),
        ("N 90 0", "lat", 90.0),
    ],
)
def test_ddm_parses(text, axis, expected) -> None:
    assert ddm_to_degrees(text, axis=axis) == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize(
    ("text", "axis", "reason"),
    [
        ("47 36.1", "lat", "no hemisphere"),
        ("E 47 36.1", "lat", "needs N or S"),
        ("N 47 61.0", "lat", "below 60"),
        ("N 91 0", "lat", "out of range"),
        ("N 47 36.1 S", "lat", "twice"),
        ("forty-seven", "lat", "not degrees and decimal minutes"),
    ],
)
def test_ddm_refuses(text, axis, reason) -> None:
    with pytest.raises(ValueError, match=reason):
        ddm_to_degrees(text, axis=axis)


@pytest.mark.parametrize("value", [47.6020567, -15.76350, -122.325, 0.0, 179.99999])
def test_ddm_round_trip(value) -> None:
    axis: Literal["lat", "lon"] = "lat" if abs(value) <= 90 else "lon"
    assert ddm_to_degrees(degrees_to_ddm(value, axis=axis), axis=axis) == pytest.approx(value, abs=1e-8)


MISSION_DDM = """\
# organisers' sheet, as typed in at the start line
[start]
latitude = "S 15 45.8100"
longitude = "W 47 52.3320"

[[cones]]
name = "bonus_a"
role = "bonus"
multiplier = 0.5
position = { latitude = "S 15 45.8000", longitude = "W 47 52.3000" }

[[cones]]
name = "goal"
role = "destination"
position = { latitude = "S 15 45.7800", longitude = "W 47 52.2720" }
"""


def test_mission_in_ddm_loads_as_decimal(tmp_path) -> None:
    path = tmp_path / "mission.toml"
    path.write_text(MISSION_DDM)
    mission = load_mission(path)
    assert isinstance(mission, Mission)
    assert mission.destination.name == "goal"
    assert mission.start.latitude_deg == pytest.approx(-(15 + 45.81 / 60))
    assert mission.cones[0].multiplier == 0.5


def test_mission_in_decimal_loads(tmp_path) -> None:
    path = tmp_path / "mission.toml"
    path.write_text(
        '[start]\nlatitude_deg = -15.7635\nlongitude_deg = -47.8722\n\n[[cones]]\nname = "goal"\n'
        'role = "destination"\nposition = { latitude_deg = -15.763, longitude_deg = -47.8712 }\n'
    )
    assert load_mission(path).destination.position.longitude_deg == -47.8712


def test_bad_value_names_the_file_and_line(tmp_path) -> None:
    path = tmp_path / "mission.toml"
    path.write_text(MISSION_DDM.replace("multiplier = 0.5", "multiplier = 1.5"))
    with pytest.raises(FileError) as info:
        load_mission(path)
    assert info.value.line == 9
    assert str(info.value).startswith(f"{path}:9: cones.0.multiplier")
    assert "less than or equal to 0.9" in str(info.value)


def test_bad_entry_in_the_second_table_of_an_array(tmp_path) -> None:
    path = tmp_path / "mission.toml"
    path.write_text(MISSION_DDM.replace('"S 15 45.7800"', '"S 15 75.7800"'))
    with pytest.raises(FileError) as info:
        load_mission(path)
    assert info.value.line == 15
    assert "minutes must be below 60" in str(info.value)


def test_unknown_key_is_refused_with_its_line(tmp_path) -> None:
    path = tmp_path / "map.toml"
    path.write_text(
        'image = "field.png"\nmetres_per_pixel = 0.25\nresolution = 3\n\n[origin]\nlatitude_deg = 1.0\n'
        "longitude_deg = 2.0\n"
    )
    with pytest.raises(FileError, match=r"map.toml:3: resolution: Extra inputs are not permitted"):
        load_file(path, MapGeoreference)


def test_missing_table_is_reported(tmp_path) -> None:
    path = tmp_path / "map.toml"
    path.write_text('image = "field.png"\nmetres_per_pixel = 0.25\n')
    with pytest.raises(FileError, match=r"map.toml: origin: Field required"):
        load_file(path, MapGeoreference)


def test_toml_syntax_error_has_line_and_column(tmp_path) -> None:
    path = tmp_path / "course.toml"
    path.write_text('name = "x"\nmap = \n')
    with pytest.raises(FileError) as info:
        load_file(path, Course)
    assert info.value.line == 2
    assert "TOML syntax" in str(info.value) and "column" in str(info.value)


def test_unreadable_files_are_refused(tmp_path) -> None:
    with pytest.raises(FileError, match="cannot read"):
        load_file(tmp_path / "absent.toml", Course)
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(FileError, match="not UTF-8"):
        load_file(binary, Course)


def test_course_needs_one_destination(tmp_path) -> None:
    path = tmp_path / "course.toml"
    path.write_text(
        'name = "two_goals"\nmap = "map.toml"\n[origin]\nlatitude_deg = 0.0\nlongitude_deg = 0.0\n'
        "[mission.start]\nlatitude_deg = 0.0\nlongitude_deg = 0.0\n"
        '[[mission.cones]]\nname = "a"\nrole = "destination"\nposition = {latitude_deg = 0.0, longitude_deg = 0.0}\n'
        '[[mission.cones]]\nname = "b"\nrole = "destination"\nposition = {latitude_deg = 0.0, longitude_deg = 0.0}\n'
    )
    with pytest.raises(FileError, match="exactly one destination cone, found 2"):
        load_file(path, Course)
