"""iMRMC input files: the writer's output read back by the format's rules, and iMRMC's own
example file (tests/fixtures/imrmc, with its provenance) read by the same reader."""

from __future__ import annotations

import csv
import hashlib
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from torchstereo.io.imrmc import IMRMCFile, read_imrmc, write_imrmc

FIXTURE = Path(__file__).parent / "fixtures" / "imrmc" / "input.imrmc"
FIXTURE_SHA256 = "ac9221637d0b0a8f119b75110cccd18a987ece445960695d7d8bb8d6f77ef048"


def study(rng, m=7, n=5, modalities=("fbp", "ir", "dl")):
    """Decision variables of several modalities on the same cases, with awkward floats."""
    scores = {}
    for k, name in enumerate(modalities):
        x = rng.normal(size=m) * 10.0 ** rng.integers(-12, 12, size=m)
        y = rng.normal(size=n) + k
        scores[name] = (x, y)
    return scores


# -- iMRMC's own example ----------------------------------------------------------------------


def fixture_rows() -> list[list[str]]:
    """The fixture's data rows, read here with the csv module after the 'BEGIN DATA:' line."""
    lines = FIXTURE.read_text().splitlines()
    start = lines.index("BEGIN DATA:")
    return [[field.strip() for field in row] for row in csv.reader(lines[start + 1 :])]


def test_fixture_is_the_stored_copy():
    assert hashlib.sha256(FIXTURE.read_bytes()).hexdigest() == FIXTURE_SHA256


def test_reads_imrmc_example_file():
    parsed = read_imrmc(FIXTURE)
    assert parsed.header == ("This is row 1 of front matter", "This is row 2 of front matter")
    assert parsed.title == "This is row 1 of front matter"
    assert parsed.counts == {} and parsed.mismatches() == {}
    assert parsed.readers == tuple(f"reader{k}" for k in range(1, 6))
    assert parsed.modalities == ("testA", "testB")
    assert parsed.absent_cases == tuple(f"negCase{k}" for k in range(1, 41))
    assert parsed.present_cases == tuple(f"posCase{k}" for k in range(1, 41))
    assert len(parsed.observations) == 800
    # every score as the csv module reads it
    rows = fixture_rows()
    expected = {(r, c, m): float(s) for r, c, m, s in rows if r != "truth"}
    assert {(r, c, m): s for r, c, m, s in parsed.observations} == expected
    truth = {c: int(s) for r, c, m, s in rows if r == "truth"}
    assert parsed.truth == truth
    reader5 = parsed.scores("reader5")
    assert reader5["testB"][1][-1] == 2.5737 and reader5["testB"][1].shape == (40,)
    with pytest.raises(ValueError, match="the file has 5 readers"):
        parsed.scores()
    with pytest.raises(ValueError, match="reader 'reader9' is not in the file"):
        parsed.scores("reader9")


def test_example_reader_rewritten_reads_back(tmp_path):
    """One reader of iMRMC's example written by write_imrmc, with its case IDs, reads back."""
    parsed = read_imrmc(FIXTURE)
    scores = parsed.scores("reader2")
    path = write_imrmc(
        tmp_path / "reader2.imrmc",
        scores,
        reader="reader2",
        case_ids=(parsed.absent_cases, parsed.present_cases),
    )
    again = read_imrmc(path)
    assert again.truth == parsed.truth
    assert sorted(again.observations) == sorted(
        row for row in parsed.observations if row[0] == "reader2"
    )
    assert again.counts == {"NR": 1, "N0": 40, "N1": 40, "NM": 2} and again.mismatches() == {}


# -- the writer -------------------------------------------------------------------------------


def test_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(0)
    scores = study(rng)
    path = write_imrmc(tmp_path / "study.imrmc", scores, description="Two\nlines of text")
    parsed = read_imrmc(path)
    assert isinstance(parsed, IMRMCFile)
    assert parsed.header == ("Two", "lines of text", "NR: 1", "N0: 7", "N1: 5", "NM: 3")
    assert parsed.counts == {"NR": 1, "N0": 7, "N1": 5, "NM": 3} and parsed.mismatches() == {}
    assert parsed.readers == ("torchstereo",) and parsed.modalities == ("fbp", "ir", "dl")
    assert parsed.absent_cases == tuple(f"absent{i}" for i in range(7))
    assert parsed.present_cases == tuple(f"present{j}" for j in range(5))
    back = parsed.scores()
    for name, (x, y) in scores.items():
        np.testing.assert_array_equal(back[name][0], x)  # bit for bit
        np.testing.assert_array_equal(back[name][1], y)


def test_layout_follows_the_format(tmp_path):
    """Header, 'BEGIN DATA:', truth rows (reader and modality 'truth'), then score rows."""
    scores = {"a": ([0.5, 1.5, -2.0], [3.0, 4.25, 1e-300]), "b": ([1, 2, 3], [4, 5, 6])}
    path = write_imrmc(tmp_path / "s.csv", scores, reader="cho", description="Title")
    text = path.read_text()
    assert text.endswith("\n") and "\r" not in text and "\n\n" not in text
    lines = text.splitlines()
    assert lines[:6] == ["Title", "NR: 1", "N0: 3", "N1: 3", "NM: 2", "BEGIN DATA:"]
    assert lines[6:12] == [
        "truth,absent0,truth,0",
        "truth,absent1,truth,0",
        "truth,absent2,truth,0",
        "truth,present0,truth,1",
        "truth,present1,truth,1",
        "truth,present2,truth,1",
    ]
    assert lines[12] == "cho,absent0,a,0.5" and lines[17] == "cho,present2,a,1e-300"
    assert lines[-1] == "cho,present2,b,6.0" and len(lines) == 12 + 12
    for line in lines[6:]:  # what iMRMC's reader does with a data row
        fields = line.split(",")
        assert len(fields) == 4 and all(re.fullmatch(r"[A-Za-z0-9_.+-]+", f) for f in fields)
        float(fields[3])


def test_accepts_torch_and_case_ids(tmp_path):
    scores = {"fbp": (torch.tensor([0.1, 0.2, 0.3]), torch.tensor([0.5, 0.7, 0.9, 1.1]))}
    ids = (["a17", "a3", "a5"], ["p0", "p1", "p2", "p9"])
    parsed = read_imrmc(write_imrmc(tmp_path / "t.imrmc", scores, case_ids=ids))
    assert parsed.absent_cases == tuple(ids[0]) and parsed.present_cases == tuple(ids[1])
    x, y = parsed.scores()["fbp"]
    np.testing.assert_array_equal(x, torch.tensor([0.1, 0.2, 0.3]).double().numpy())
    assert y.shape == (4,)


def test_replaces_an_existing_file_atomically(tmp_path):
    path = tmp_path / "s.imrmc"
    path.write_text("old\n")
    good = {"fbp": ([0.0, 1.0, 2.0], [3.0, 4.0, 5.0])}
    with pytest.raises(ValueError):
        write_imrmc(path, {"fbp": ([0.0, 1.0, np.nan], [3.0, 4.0, 5.0])})
    assert path.read_text() == "old\n"  # a refused write leaves the file as it was
    write_imrmc(path, good)
    assert read_imrmc(path).scores()["fbp"][1].tolist() == [3.0, 4.0, 5.0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.imrmc"]  # no temporary left


GOOD = ([0.0, 1.0, 2.0], [3.0, 4.0, 5.0])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"scores": {}}, "non-empty dict"),
        ({"scores": {"fbp": GOOD, "ir": ([0.0, 1.0], [3.0, 4.0, 5.0])}}, "needs at least 3"),
        (
            {"scores": {"fbp": GOOD, "ir": ([0.0, 1.0, 2.0, 3.0], [3.0, 4.0, 5.0])}},
            r"scores\['ir'\]\[0\] has 4 values but scores\['fbp'\]\[0\] has 3",
        ),
        ({"scores": {"fbp": ([0.0, np.inf, 1.0], GOOD[1])}}, r"scores\['fbp'\]\[0\]\[1\] is inf"),
        ({"scores": {"fbp": GOOD[0]}}, r"scores\['fbp'\] must be a \(t_absent, t_present\)"),
        ({"scores": {"f b": GOOD}}, "no commas or whitespace"),
        ({"scores": {"f,b": GOOD}}, "no commas or whitespace"),
        ({"scores": {"truth": GOOD}}, "reserves it for the truth rows"),
        ({"reader": "-1"}, "reserves it for the truth rows"),
        ({"reader": "truth"}, "reserves it for the truth rows"),
        ({"reader": ""}, "reader must be a non-empty string"),
        ({"description": "scan N0: 4"}, "cannot hold N0:"),
        ({"description": "ok\nbegin data: here"}, "cannot hold 'BEGIN DATA:'"),
        ({"description": "title\nx"}, "line 2 has one character"),
        ({"description": "café"}, "printable ASCII"),
        ({"description": ""}, "non-empty text"),
        ({"case_ids": (["a", "b", "c"], ["d", "e"])}, r"case_ids\[1\] has 2 IDs for 3 cases"),
        ({"case_ids": (["a", "b", "c"], ["d", "e", "a"])}, r"case_ids\[1\]\[2\] = 'a' repeats"),
        ({"case_ids": (["a", "b", "c d"], ["d", "e", "f"])}, r"case_ids\[0\]\[2\] must be"),
        ({"path": "scores.txt"}, "must end in one of"),
    ],
)
def test_bad_input_is_refused_before_writing(tmp_path, kwargs, message):
    arguments = {"scores": {"fbp": GOOD}, **kwargs}
    path = tmp_path / arguments.pop("path", "s.imrmc")
    scores = arguments.pop("scores")
    with pytest.raises(ValueError, match=message):
        write_imrmc(path, scores, **arguments)
    assert list(tmp_path.iterdir()) == []


# -- the reader on malformed files ------------------------------------------------------------

TRUTH = "\n".join(
    [f"truth,n{i},truth,0" for i in range(3)] + [f"truth,p{i},truth,1" for i in range(3)]
)
SCORES = "\n".join(f"r1,{c},m,{k}.5" for k, c in enumerate(["n0", "n1", "n2", "p0", "p1", "p2"]))


def read_text(tmp_path, text: str) -> IMRMCFile:
    path = tmp_path / "f.imrmc"
    path.write_text(text)
    return read_imrmc(path)


def test_reader_follows_imrmc_line_rules(tmp_path):
    """Old '-1' truth readers, trailing commas, spaces inside fields, CRLF, empty header lines."""
    old = TRUTH.replace("truth,", "-1,").replace(",truth,", ",0,")
    text = "Title\n\nN0: 3\nn1:3\nBEGIN DATA:\n" + old + "\n" + SCORES.replace(",m,", ", m ,")
    text = re.sub(r"(r1,p2,.*)", r"\1,", re.sub(r"(r1,p1,.*)", r"\1,,", text))
    assert "m ,4.5,,\n" in text and text.endswith("m ,5.5,")
    parsed = read_text(tmp_path, text.replace("\n", "\r\n"))
    assert parsed.header == ("Title", "", "N0: 3", "n1:3")
    assert parsed.counts == {"N0": 3, "N1": 3} and parsed.mismatches() == {}
    assert parsed.truth == {"n0": 0, "n1": 0, "n2": 0, "p0": 1, "p1": 1, "p2": 1}
    assert parsed.scores()["m"][1].tolist() == [3.5, 4.5, 5.5]
    assert read_text(tmp_path, "BEGIN DATA:\n" + TRUTH + "\n" + SCORES).header == ()
    assert read_text(tmp_path, "NM: 2\nBEGIN DATA:\n" + TRUTH + "\n" + SCORES).mismatches() == {
        "NM": (2, 1)
    }


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("Title\n" + TRUTH + "\n" + SCORES, "no line beginning 'BEGIN DATA:'"),
        ("x N0: 3\nBEGIN DATA:\n" + TRUTH, r"f.imrmc:1: a header line holding N0:"),
        ("N1: three\nBEGIN DATA:\n" + TRUTH, "must be 'N1: <integer>'"),
        ("T\nok\nBEGIN DATA:\n" + TRUTH, r"f.imrmc:1: a line of one character"),
        ("Title\nBEGIN DATA:\n" + TRUTH + "\n\n" + SCORES, r"f.imrmc:9: .* got 1 in ''"),
        ("Title\nBEGIN DATA:\n" + TRUTH + "\nr1,n0,m", r"f.imrmc:9: .*\(4 fields\); got 3"),
        ("Title\nBEGIN DATA:\n" + TRUTH + "\nr1,n0,m,1,2", "got 5"),
        ("Title\nBEGIN DATA:\ntruth,n0,truth,0.0\n" + SCORES, "truth of case 'n0' must be 0 or 1"),
        ("Title\nBEGIN DATA:\n" + TRUTH + "\ntruth,n0,truth,1", "a second truth row for case 'n0'"),
        ("Title\nBEGIN DATA:\n" + TRUTH + "\nr1,q7,m,1.0", "case 'q7' has no truth row"),
        ("Title\nBEGIN DATA:\n" + TRUTH + "\nr1,n0,m,NaN", "finite number; got 'NaN'"),
        ("Title\nBEGIN DATA:\n" + TRUTH + "\nr1,n0,m,1_0", "finite number; got '1_0'"),
        ("Title\nBEGIN DATA:\n" + TRUTH + "\nr1,n0,m,1e999", "finite number"),
        ("Title\nBEGIN DATA:\n" + TRUTH + "\n" + SCORES + "\nr1,n1,m,2", "a second score"),
    ],
)
def test_reader_refuses_malformed_files(tmp_path, text, message):
    with pytest.raises(ValueError, match=message):
        read_text(tmp_path, text)


def test_default_description_is_a_valid_header(tmp_path):
    parsed = read_imrmc(write_imrmc(tmp_path / "one.imrmc", {"N0": GOOD}))
    assert parsed.title == (
        "torchstereo observer decision variables of 1 modality (N0) on 3 signal-absent and "
        "3 signal-present cases"
    )
    assert parsed.counts == {"NR": 1, "N0": 3, "N1": 3, "NM": 1}
