"""The controller-side files agree with each other: one wiring, wherever it is written down."""

import re
from pathlib import Path
from xml.etree import ElementTree as ET

import pytest
from rsi_helpers import rsi_config

from smvs_cli.config import config_dir
from smvs_cli.config.rsi import load_rsi
from smvs_cli.rsi.krc_files import receive_wiring, wiring_table, write_krc_files

README = Path(__file__).resolve().parents[1] / "hil" / "README.md"
AK_TAGS = [f"AK.A{i}" for i in range(1, 7)]


def _files(cfg, tmp_path):
    """The files as written for the controller (CRLF), parsed back: (xml root, notes text)."""
    paths = {p.name: p for p in write_krc_files(cfg, tmp_path)}
    name = cfg.krc.program_name
    root = ET.fromstring(paths[f"{name}_ethernet.xml"].read_bytes())  # valid XML, as it is
    notes = paths[f"{name}_objects.txt"].read_bytes().decode("ascii")
    return root, notes


def _xml_outputs(root):
    """INDX -> TAG of the RECEIVE elements of the ethernet XML."""
    out = {}
    for el in root.find("RECEIVE").iter("ELEMENT"):
        indx = int(el.get("INDX"))
        assert indx not in out, f"INDX {indx} used twice"
        out[indx] = el.get("TAG")
    return out


def _notes_outputs(notes):
    """INDX -> (TAG, where it goes) from the objects notes' "Output N (TAG) -> target" lines."""
    out = {}
    for m in re.finditer(r"^\s*Output (\d+) \((\S+)\)\s+-> (.+?)\s*$", notes, re.M):
        indx = int(m[1])
        assert indx not in out, f"output {indx} listed twice"
        out[indx] = (m[2], m[3])
    return out


@pytest.mark.parametrize(
    ("receive", "expected"),
    [
        (("Stop", "AK"), ["Stop", *AK_TAGS]),
        (("AK", "Stop"), [*AK_TAGS, "Stop"]),
        (("AK",), AK_TAGS),
    ],
)
def test_ethernet_xml_and_objects_notes_wire_the_same_outputs(tmp_path, receive, expected):
    cfg = rsi_config(protocol={"receive": receive})
    root, notes = _files(cfg, tmp_path)
    xml_out = _xml_outputs(root)
    notes_out = _notes_outputs(notes)
    # outputs 1..n, in the order of protocol.receive, the same signal on each in both files
    assert sorted(xml_out) == list(range(1, len(expected) + 1))
    assert [xml_out[i] for i in sorted(xml_out)] == expected
    assert {i: tag for i, (tag, _) in notes_out.items()} == xml_out
    # and each goes where its signal belongs: AK.Ai to the AXISCORR input of axis i
    for tag, target in notes_out.values():
        if tag.startswith("AK."):
            assert target == f"AXISCORR input Corr{tag[3:]}"
        else:
            assert tag == "Stop" and target.startswith("STOP object")
    assert ("STOP object" in notes) == ("Stop" in receive)
    # the generator's own list is what both were written from
    wiring = receive_wiring(cfg)
    assert {c.indx: c.tag for c in wiring} == xml_out
    types = {el.get("TAG"): el.get("TYPE") for el in root.find("RECEIVE").iter("ELEMENT")}
    assert types == {c.tag: c.type for c in wiring}
    assert set(types.values()) <= {"BOOL", "DOUBLE"}


def test_readme_wiring_table_is_the_generated_one():
    text = README.read_text()
    m = re.search(r"<!-- wiring:begin[^>]*-->\n(.*?)<!-- wiring:end -->", text, re.S)
    assert m is not None, "hil/README.md lacks the <!-- wiring:begin --> ... end markers"
    assert m[1] == wiring_table(load_rsi("default")), (
        "hil/README.md's wiring table differs from wiring_table(load_rsi('default')): regenerate it"
    )
    # it says what the default ethernet XML says: Stop on 1, AK.A1..A6 on 2..7
    rows = re.findall(r"^\| (\d+) \| `([^`]+)` \|", m[1], re.M)
    assert rows == [(str(i + 1), tag) for i, tag in enumerate(["Stop", *AK_TAGS])]


SHIPPED = sorted(p.name for p in (config_dir() / "rsi").glob("*.yaml"))


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_rsi_config_loads_and_gives_consistent_files(tmp_path, name):
    cfg = load_rsi(config_dir() / "rsi" / name)
    root, notes = _files(cfg, tmp_path)
    send = [e.get("TAG") for e in root.find("SEND").iter("ELEMENT")]
    assert send == ["DEF_" + s for s in cfg.protocol.send]
    assert {i: tag for i, (tag, _) in _notes_outputs(notes).items()} == _xml_outputs(root)


def test_the_kroshu_config_is_shipped():
    assert "kroshu.yaml" in SHIPPED and "default.yaml" in SHIPPED
