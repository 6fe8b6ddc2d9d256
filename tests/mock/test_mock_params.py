"""Parameter table: 4.7 names first, other versions' names as scaled aliases, volatile values."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sitl_mock.params import PARAM_ALIASES, PARAM_BY_NAME, PARAM_DEFS, ParamError, ParamStore
from sitl_mock.vehicle import Vehicle


def test_the_list_has_the_4_7_names_and_every_alias_points_at_a_listed_parameter() -> None:
    names = [d.name for d in PARAM_DEFS]
    assert "MAV_SYSID" in names and "MAV_GCS_SYSID" in names
    assert "SYSID_THISMAV" not in names and "SYSID_MYGCS" not in names
    for a in PARAM_ALIASES.values():
        assert a.primary in PARAM_BY_NAME and a.name not in PARAM_BY_NAME


@pytest.mark.parametrize(
    ("alias", "primary", "alias_value", "primary_value"),
    [
        ("SYSID_THISMAV", "MAV_SYSID", 7.0, 7.0),
        ("SYSID_MYGCS", "MAV_GCS_SYSID", 200.0, 200.0),
        ("PSC_JERK_D", "PSC_JERK_Z", 50.0, 50.0),
        ("PSC_D_JERK", "PSC_JERK_Z", 20.0, 20.0),
        ("PSC_D_ACC_P", "PSC_ACCZ_P", 0.03, 0.3),
        ("PSC_D_ACC_IMAX", "PSC_ACCZ_IMAX", 0.7, 700.0),
        ("PSC_D_VEL_IMAX", "PSC_VELZ_IMAX", 5.0, 500.0),
        ("PSC_D_POS_P", "PSC_POSZ_P", 1.5, 1.5),
        ("WP_ACC_Z", "WPNAV_ACCEL_Z", 2.0, 200.0),
        ("WP_SPD_UP", "WPNAV_SPEED_UP", 1.0, 100.0),
    ],
)
def test_an_alias_reads_and_writes_its_parameter_in_its_own_units(
    alias: str, primary: str, alias_value: float, primary_value: float
) -> None:
    store = ParamStore()
    assert store.get(alias) == pytest.approx(store.get(primary) * PARAM_ALIASES[alias].scale)
    assert store.set(alias, alias_value) == pytest.approx(alias_value)
    assert store.get(primary) == pytest.approx(primary_value)
    store.set(primary, primary_value * 2)
    assert store.get(alias) == pytest.approx(alias_value * 2)
    assert alias in store


def test_unknown_and_non_finite_values_are_refused_under_an_alias_too() -> None:
    store = ParamStore()
    with pytest.raises(ParamError):
        store.set("SYSID_THISMAV", float("nan"))
    with pytest.raises(ParamError):
        store.get("PSC_D_NOPE")


def test_a_state_file_written_with_the_old_names_still_loads(tmp_path: Path) -> None:
    path = tmp_path / "params.json"
    path.write_text(json.dumps({"format": 1, "params": {"SYSID_THISMAV": 5, "SYSID_MYGCS": 9}}))
    store = ParamStore(path=path)
    store.load()
    assert store.get("MAV_SYSID") == 5.0 and store.get("MAV_GCS_SYSID") == 9.0
    store.set("GUID_TIMEOUT", 1.0)
    store.save()
    saved = json.loads(path.read_text())["params"]
    assert saved == {"MAV_SYSID": 5.0, "MAV_GCS_SYSID": 9.0, "GUID_TIMEOUT": 1.0}


def test_a_volatile_value_reads_back_but_is_not_saved_until_set(tmp_path: Path) -> None:
    store = ParamStore(path=tmp_path / "params.json")
    v0 = store.version
    store.set_volatile("MOT_THST_HOVER", 0.37)
    assert store.get("MOT_THST_HOVER") == pytest.approx(0.37) and store.version > v0
    assert not store.dirty
    store.save()
    assert "MOT_THST_HOVER" not in json.loads(store.path.read_text())["params"]  # type: ignore[union-attr]
    store.set("MOT_THST_HOVER", 0.36)
    assert store.dirty and store.get("MOT_THST_HOVER") == pytest.approx(0.36)


def test_the_gcs_failsafe_counts_only_heartbeats_from_mav_gcs_sysid_set_under_either_name() -> None:
    store = ParamStore()
    store.set("SYSID_MYGCS", 42)  # the 4.6 name
    v = Vehicle(store)
    v.gcs_heartbeat(255)
    assert v.gcs_last_seen_s is None
    v.time_s = 3.0
    v.gcs_heartbeat(42)
    assert v.gcs_last_seen_s == 3.0
    assert v.sysid == 1 and store.get("MAV_GCS_SYSID") == 42.0
