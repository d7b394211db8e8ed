"""The help texts: ``python -m torchstereo --help`` (a Hydra help template whose lists are
generated from the configs), docs/config.md (generated, never stale) and the benchmarks'
argparse command line."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from torchstereo import docs
from torchstereo.bench import __main__ as bench
from torchstereo.settings import setting_docs

ROOT = Path(__file__).resolve().parent.parent


def _experiments() -> list[str]:
    return sorted(p.stem for p in (ROOT / "conf" / "experiment").glob("*.yaml"))


@pytest.fixture(scope="module")
def help_text() -> str:
    done = subprocess.run(
        [sys.executable, "-m", "torchstereo", "background=lumpy", "n_images=1234", "--help"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_help_describes_the_tool_not_hydra(help_text):
    assert help_text.startswith("torchstereo: Hotelling model-observer detectability")
    assert "powered by Hydra" not in help_text and "== Config ==" not in help_text
    assert "docs/config.md" in help_text and "--hydra-help" in help_text


def test_help_lists_every_experiment_with_its_own_leading_comment(help_text):
    lines = help_text.splitlines()
    for name in _experiments():
        comment = docs.leading_comment((ROOT / "conf" / "experiment" / f"{name}.yaml").read_text())
        (line,) = [line for line in lines if line.split()[:1] == [name]]
        assert line.split(None, 1)[1] == docs.summary(comment)
        assert len(line) <= 100


def test_help_lists_the_groups_with_the_current_choice_and_the_most_used_keys(help_text):
    lines = help_text.splitlines()
    (background,) = [line for line in lines if line.split()[:1] == ["background"]]
    assert "[lumpy]" in background and "white" in background and "[white]" not in background
    for group in ("signal", "render", "display", "estimator", "channels", "fabric", "observer"):
        assert any(line.split()[:1] == [group] for line in lines), group
    assert len(docs.MOST_USED_KEYS) == 5
    for key in docs.MOST_USED_KEYS:
        assert any(line.strip().startswith(key) for line in lines), key
    assert "  n_images=1234  images per class" in help_text  # the value of this command line


def test_summary_is_the_first_sentence_in_one_line():
    assert docs.summary("Paper Fig. 6: a thing. More here.") == "Paper Fig. 6: a thing"
    long = "A subject that is long enough: " + "word " * 40
    assert docs.summary(long) == "A subject that is long enough"
    assert len(docs.summary("x" * 30 + " " + "y " * 60)) <= 76


def test_config_reference_is_up_to_date():
    assert docs.undocumented_keys() == []
    current = (ROOT / "docs" / "config.md").read_text(encoding="utf-8")
    assert current == docs.config_markdown(), "run python -m torchstereo.docs"


def test_config_reference_documents_every_key_with_unit_and_range():
    text = docs.config_markdown()
    for _, doc in docs.all_key_docs():
        assert f"| `{doc.key}` |" in text, doc.key
    row = next(line for line in text.splitlines() if line.startswith("| `render.beta` |"))
    meaning = "Ω3, stereo angle in degrees (cameras at ±β/2)"
    assert row == f"| `render.beta` | `0.0` | {meaning} | degrees | [-90, 90] |"


#: Keys that legitimately have no allowed values (none today: every key says what it takes).
WITHOUT_ALLOWED: frozenset[str] = frozenset()


def test_every_key_of_every_config_file_has_a_meaning_and_allowed_values():
    found = docs.all_key_docs()
    files = {file for file, _ in found}
    assert {"config.yaml", "background/white.yaml", "observer/stereo_v.yaml"} <= files
    assert "experiment/user_images.yaml" in files  # its own images.* node
    assert len(found) > 200  # every option file's keys, not only the defaults
    for file, doc in found:
        assert doc.meaning, f"{file}: {doc.key} has no meaning"
        assert doc.allowed or doc.key in WITHOUT_ALLOWED, f"{file}: {doc.key} has no allowed values"


def test_a_key_of_several_options_of_a_group_has_one_unit_and_range():
    seen: dict[str, tuple[str, str, str]] = {}
    several = set()
    for file, doc in docs.all_key_docs():
        if file.startswith("experiment/"):
            continue  # an experiment's own node is one file's
        if doc.key in seen:
            several.add(doc.key)
            first, unit, allowed = seen[doc.key]
            assert (doc.unit, doc.allowed) == (unit, allowed), f"{doc.key}: {file} vs {first}"
        else:
            seen[doc.key] = (file, doc.unit, doc.allowed)
    assert {"background.size", "channels.width", "observer.name", "render.method"} <= several


def test_run_settings_keep_their_unit_and_range_in_the_settings_only():
    comments = docs.key_comments(_config_text())
    declared = setting_docs()
    assert "n_images" in comments and "n_images" in declared
    for key, (_, unit, allowed) in comments.items():
        if key in declared:
            assert (unit, allowed) == ("", ""), f"{key}: its unit and range are in settings.py"
    own = {doc.key: doc for doc in docs.documented_keys(_config_text(), None)}
    assert own["roi"].unit == "pixels or voxels" and own["seed"].allowed == "integer ≥ 0"


def _config_text() -> str:
    return (ROOT / "conf" / "config.yaml").read_text(encoding="utf-8")


def test_a_key_without_documentation_is_reported(tmp_path, monkeypatch):
    conf = tmp_path / "conf"
    shutil.copytree(ROOT / "conf", conf)
    monkeypatch.setattr(docs, "conf_root", lambda: conf)
    assert docs.undocumented_keys() == []
    mip = conf / "render" / "mip.yaml"
    text = mip.read_text(encoding="utf-8")
    beta = "beta: 0.0                # Ω3, stereo angle in degrees (cameras at ±β/2)\n"
    assert beta in text
    mip.write_text(text.replace(beta, "beta: 0.0\n"), encoding="utf-8")  # and its annotation
    config = conf / "config.yaml"  # a run setting takes its meaning from the file's comment
    config.write_text(_config_text().replace("seed: 0                  # volume", "seed: 0\n# "))
    rtol = conf / "estimator" / "theoretical.yaml"
    rtol.write_text(
        rtol.read_text(encoding="utf-8").replace("#   allowed: null or number ≥ 0\n", "")
    )
    missing = docs.undocumented_keys()
    assert "render/mip.yaml: render.beta" in missing and "config.yaml: seed" in missing
    assert "estimator/theoretical.yaml: estimator.pinv.rtol" in missing
    assert "estimator/theoretical.yaml: estimator.pinv.atol" not in missing  # (its unit stays)
    assert docs.main(["--output", str(tmp_path / "config.md")]) == 1


def test_docs_check_fails_on_a_stale_file(tmp_path, capsys):
    stale = tmp_path / "config.md"
    stale.write_text("# old\n")
    assert docs.main(["--output", str(stale), "--check"]) == 1
    assert docs.main(["--output", str(stale)]) == 0
    assert docs.main(["--output", str(stale), "--check"]) == 0


def test_inline_comments_follow_nesting():
    text = "a: 1  # one\nb:\n  c: 2   # two\n  d: 3\ne: [1, 2]  # list\n"
    assert docs.inline_comments(text) == {"a": "one", "b.c": "two", "e": "list"}


def test_a_key_comment_gives_the_meaning_then_the_unit_and_allowed_values():
    text = (
        "# a file\n"
        "std: 1.0        # standard deviation σ\n"
        "                # of the noise\n"
        "                #   unit: data units; allowed: number > 0\n"
        "bare: 2\n"
        "sweep: null     # a grid\n"
        "                #   unit: degrees; display scale; allowed: null, or lists under\n"
        "                #     the keys beta, amplitude\n"
        "# a comment about what follows, not a continuation\n"
        "node:\n"
        "  kind: a       # which one\n"
        "                #   allowed: a | b\n"
        "  # about size, left of the comment column: not kind's\n"
        "  size: 3       # edge\n"
        "                #   unit: voxels\n"
    )
    assert docs.key_comments(text) == {
        "std": ("standard deviation σ of the noise", "data units", "number > 0"),
        "sweep": (
            "a grid",
            "degrees; display scale",
            "null, or lists under the keys beta, amplitude",
        ),
        "node.kind": ("which one", "", "a | b"),
        "node.size": ("edge", "voxels", ""),
    }
    found = {doc.key: doc for doc in docs.documented_keys(text, "group")}
    assert found["group.bare"] == docs.KeyDoc("group.bare", 2, "", "", "")  # undocumented
    assert found["group.std"].default == 1.0 and found["group.node.size"].unit == "voxels"
    assert docs.parse_annotation("allowed: x | y") == ("", "x | y")
    with pytest.raises(ValueError, match="unit:"):
        docs.parse_annotation("voxels")


# ---------------------------------------------------------------------------- bench
def test_bench_help_is_plain_text_with_every_benchmark(capsys):
    assert bench.main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "`" not in out and ":class:" not in out
    for name in (*bench.BENCHMARKS, "all"):
        assert f"\n    {name}" in out, name
    assert bench.main([]) == 0
    assert capsys.readouterr().out.startswith("usage: python -m torchstereo.bench")


def test_bench_passes_options_to_the_benchmark(capsys):
    assert bench.main(["nope"]) == 2
    assert "unknown benchmark 'nope'" in capsys.readouterr().out
    with pytest.raises(SystemExit) as stop:  # the benchmark's own parser answers --help
        bench.main(["speed-vs-error", "--help"])
    assert stop.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: python -m torchstereo.bench speed-vs-error") and "`" not in out
