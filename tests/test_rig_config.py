"""The rig config: the shipped examples load; unknown keys, bad values and a missing
key are errors naming the key; paths are relative to the file."""

from __future__ import annotations

import pytest
import yaml

from tubeherd.errors import ScenarioError
from tubeherd.plants.hardware.config import RigConfig, load_rig, parse_rig

from .conftest import ROOT

RIGS = ROOT / "examples" / "rigs"


@pytest.mark.parametrize("name", ["mona.yaml", "mona-rehearsal.yaml"])
def test_shipped_rigs_load(name):
    cfg = load_rig(RIGS / name)
    assert cfg.key_file == str(RIGS.resolve() / "rig.key")
    assert cfg.live.lifetime == 0.3 and cfg.robots.v_max == 0.15
    assert {r.id for r in cfg.link.robots} == {1, 2}


def test_rehearsal_differs_from_the_rig_only_in_its_addresses():
    rig, reh = load_rig(RIGS / "mona.yaml"), load_rig(RIGS / "mona-rehearsal.yaml")
    assert rig.robots == reh.robots and rig.live == reh.live and rig.scenario == reh.scenario
    assert all(r.host == "127.0.0.1" for r in reh.link.robots)


def _base(**kw):
    d = yaml.safe_load((RIGS / "mona-rehearsal.yaml").read_text())
    d.update(kw)
    return d


def _problems(data) -> list[str]:
    with pytest.raises(ScenarioError) as e:
        parse_rig(data, "rig.yaml")
    return e.value.problems


def test_errors_name_the_key():
    assert _problems(_base(colour="red")) == ["colour: unknown key"]
    d = _base()
    d["link"]["robots"][1]["port"] = 70000
    assert any(p.startswith("link.robots.1.port = 70000") for p in _problems(d))
    d = _base()
    d["link"]["robots"][1]["id"] = 1
    assert any("ids 1 and 2" in p for p in _problems(d))
    assert any("exactly one of key_file and key_env" in p for p in _problems(_base(key_env="K")))
    assert any("live.lifetime" in p for p in _problems(_base(live={"lifetime": 2.0})))
    assert any(
        "resend_interval 0.5 s must be below the lifetime" in p
        for p in _problems(_base(live={"resend_interval": 0.5}))
    )
    assert any("unknown camera 'webcam'" in p for p in _problems(_base(camera={"kind": "webcam"})))


def test_serial_link():
    cfg = parse_rig(_base(link={"kind": "serial", "port": "/dev/ttyUSB0"}))
    assert cfg.link.kind == "serial" and cfg.link.baudrate == 115200


def test_every_field_is_described_with_a_unit_or_a_meaning():
    def walk(model):
        for name, f in model.model_fields.items():
            assert f.description, f"{model.__name__}.{name}"
            ann = f.annotation
            for sub in getattr(ann, "__args__", (ann,)):
                if isinstance(sub, type) and issubclass(sub, RigConfig.__mro__[1]):
                    walk(sub)

    walk(RigConfig)
