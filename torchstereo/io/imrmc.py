"""iMRMC input files (``.imrmc``): per-case scores of one or more modalities for MRMC analysis.

The format is the one the FDA's iMRMC program reads (DIDSR/iMRMC, ``src/mrmc/core/InputFile.java``,
and the R package's ``doAUCmrmc``; example ``Rpackage/iMRMC/tests/testthat/input.imrmc``):

- free-text header lines; the first is the study's title. A header line holding ``N0:``,
  ``N1:``, ``NR:`` or ``NM:`` (in any case) must begin with it and give an integer after it:
  the numbers of signal-absent cases, signal-present cases, readers and modalities. iMRMC
  compares them with the data and, where they differ, says so and uses the data's;
- a line beginning ``BEGIN DATA:``;
- one row per observation, ``readerID,caseID,modalityID,score``, separated by commas
  (whitespace inside a field is removed). Truth rows have the reader ``truth`` (iMRMC also
  reads ``-1``, its older spelling), any modality (``truth`` by convention, which the R package
  requires) and the score ``0`` (signal-absent) or ``1`` (signal-present), one row per case.
  Every other row is a score of a case that has a truth row; a (reader, case, modality) is
  scored once. IDs are strings; a case is absent or present, never both.

iMRMC's reader also drops a trailing ``,`` (and everything from a ``,,`` at the end of a line),
fails on a line of one character, and keeps a reader's scores in a modality only where the
reader scored more than two cases of each class.

:func:`write_imrmc` writes the decision variables of an observer for one reader (the model
observer) and any number of modalities on the same cases, atomically (:mod:`._atomic`), with
the counts in the header and every score written as Python's shortest ``repr`` that reads
back to the same float64. :func:`read_imrmc` parses a file by the rules above and raises
ValueError on a malformed one (docs/design.md, Paired comparisons and repeated splits).

Example:
    >>> import tempfile, pathlib
    >>> folder = pathlib.Path(tempfile.mkdtemp())
    >>> scores = {"fbp": ([0.1, 0.4, 0.2], [0.9, 0.3, 1.2]),
    ...           "ir": ([0.0, 0.5, 0.1], [1.1, 0.8, 1.0])}
    >>> path = write_imrmc(folder / "study.imrmc", scores)
    >>> study = read_imrmc(path)
    >>> study.counts, study.modalities, study.scores()["ir"][1].tolist()
    ({'NR': 1, 'N0': 3, 'N1': 3, 'NM': 2}, ('fbp', 'ir'), [1.1, 0.8, 1.0])
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from torchstereo.io._atomic import atomic_write
from torchstereo.stats.roc import _decisions

__all__ = ["IMRMCFile", "read_imrmc", "write_imrmc"]

BEGIN_DATA = "BEGIN DATA:"
HEADER_KEYS = ("N0", "N1", "NR", "NM")
TRUTH_READERS = ("truth", "-1")
TRUTH_MODALITY = "truth"
SUFFIXES = (".imrmc", ".csv")  # the raw-data files iMRMC's file dialog opens
MIN_CASES = 3  # iMRMC keeps a reader's scores only with more than two cases of each class
_ID = re.compile(r"[A-Za-z0-9_.+-]+")
_WHITESPACE = re.compile(r"\s")
_LINE_BREAK = re.compile(r"\r\n|\r|\n")  # where Java's BufferedReader.readLine ends a line
_INTEGER = re.compile(r"\s*[+-]?[0-9]+\s*")
# a decimal number as both Java's Double.valueOf and R's read.csv read it
_NUMBER = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")


def _check_id(value, name: str, *, reserved: tuple[str, ...] = ()) -> str:
    """``value`` as an iMRMC ID: a non-empty string of ``A–Z a–z 0–9 _ . + -``, or ValueError."""
    if not isinstance(value, str) or not _ID.fullmatch(value):
        raise ValueError(
            f"{name} must be a non-empty string of letters, digits and _ . + - (no commas or "
            f"whitespace, which iMRMC's rows cannot hold); got {value!r}"
        )
    if value in reserved:
        raise ValueError(f"{name} cannot be {value!r}: iMRMC reserves it for the truth rows")
    return value


def _check_description(description: str) -> list[str]:
    """The header lines of ``description``, or ValueError where iMRMC would misread one."""
    if not isinstance(description, str) or not description.strip():
        raise ValueError(f"description must be non-empty text; got {description!r}")
    lines = description.split("\n")
    for number, line in enumerate(lines, 1):
        upper = line.upper()
        if not line.isascii() or not line.isprintable():
            raise ValueError(
                f"description line {number} must be printable ASCII (no tabs or carriage "
                f"returns); got {line!r}"
            )
        if BEGIN_DATA in upper:
            raise ValueError(f"description line {number} cannot hold {BEGIN_DATA!r}: {line!r}")
        keys = [key for key in HEADER_KEYS if f"{key}:" in upper]
        if keys:
            raise ValueError(
                f"description line {number} cannot hold {keys[0]}: (iMRMC reads it as a count; "
                f"the counts are written for you): {line!r}"
            )
        if len(line) == 1:
            raise ValueError(
                f"description line {number} has one character, which iMRMC's reader cannot "
                f"read: {line!r}"
            )
    return lines


def _case_ids(case_ids, m: int, n: int) -> tuple[list[str], list[str]]:
    if case_ids is None:
        return [f"absent{i}" for i in range(m)], [f"present{j}" for j in range(n)]
    if isinstance(case_ids, (str, bytes)) or len(case_ids) != 2:
        raise ValueError("case_ids must be a pair (absent_ids, present_ids) of lists of strings")
    absent, present = (list(ids) for ids in case_ids)
    for ids, size, name in ((absent, m, "case_ids[0]"), (present, n, "case_ids[1]")):
        if len(ids) != size:
            raise ValueError(f"{name} has {len(ids)} IDs for {size} cases")
        for k, value in enumerate(ids):
            _check_id(value, f"{name}[{k}]")
    seen: dict[str, str] = {}
    for name, ids in (("case_ids[0]", absent), ("case_ids[1]", present)):
        for k, value in enumerate(ids):
            if value in seen:
                raise ValueError(
                    f"{name}[{k}] = {value!r} repeats {seen[value]}; every case needs its own ID"
                )
            seen[value] = f"{name}[{k}]"
    return absent, present


def write_imrmc(
    path: str | os.PathLike,
    scores: Mapping,
    *,
    reader: str = "torchstereo",
    description: str | None = None,
    case_ids: tuple[Sequence[str], Sequence[str]] | None = None,
) -> Path:
    """Write the decision variables ``scores`` as an iMRMC input file at ``path``.

    ``scores`` maps each modality's ID to its ``(t_absent, t_present)`` decision variables
    (m,) and (n,) for the same m signal-absent and n signal-present cases in the same order,
    m, n ≥ 3 (iMRMC ignores a reader with fewer than three cases of a class). ``reader`` is the
    reader ID of every score row; the modality IDs are the keys. IDs are strings of letters,
    digits and ``_ . + -``; ``truth`` (and ``-1`` as a reader) are reserved. ``case_ids`` is
    ``(absent_ids, present_ids)``, all distinct; by default ``absent0 … absent{m-1}`` and
    ``present0 … present{n-1}``, the positions in each class's arrays. ``description`` is the
    free-text header (its first line the title), printable ASCII without ``BEGIN DATA:`` or the
    count keys; the ``NR:``, ``N0:``, ``N1:``, ``NM:`` lines follow it.

    The file is the header, ``BEGIN DATA:``, the m + n truth rows ``truth,<case>,truth,0|1``,
    then one row ``<reader>,<case>,<modality>,<score>`` per modality and case. ``path`` must end
    in ``.imrmc`` or ``.csv`` (the files iMRMC opens); an existing file is replaced atomically.
    Everything is checked before anything is written: non-finite scores, modalities of
    different lengths and bad IDs raise ValueError naming the argument. Returns the path.
    """
    path = Path(path)
    if path.suffix.lower() not in SUFFIXES:
        raise ValueError(f"path must end in one of {SUFFIXES} (iMRMC opens only these); got {path}")
    if not isinstance(scores, Mapping) or not scores:
        raise ValueError(
            "scores must be a non-empty dict {modality: (t_absent, t_present)}; "
            f"got {scores!r:.80}"
        )
    reader = _check_id(reader, "reader", reserved=(*TRUTH_READERS,))
    values: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for modality, pair in scores.items():
        label = f"scores[{modality!r}]"
        _check_id(
            modality, f"the modality {modality!r} (a key of scores)", reserved=(TRUTH_MODALITY,)
        )
        if isinstance(pair, (str, bytes)) or not hasattr(pair, "__len__") or len(pair) != 2:
            raise ValueError(f"{label} must be a (t_absent, t_present) pair")
        values[modality] = (
            _decisions(pair[0], f"{label}[0]", minimum=MIN_CASES),
            _decisions(pair[1], f"{label}[1]", minimum=MIN_CASES),
        )
    names = list(values)
    first = values[names[0]]
    for modality in names[1:]:
        for k in (0, 1):
            if values[modality][k].size != first[k].size:
                raise ValueError(
                    f"scores[{modality!r}][{k}] has {values[modality][k].size} values but "
                    f"scores[{names[0]!r}][{k}] has {first[k].size}; the modalities must hold "
                    "the same cases in the same order"
                )
    m, n = first[0].size, first[1].size
    absent_ids, present_ids = _case_ids(case_ids, m, n)
    if description is None:
        description = (
            f"torchstereo observer decision variables of {len(names)} "
            f"{'modality' if len(names) == 1 else 'modalities'} ({' '.join(names)}) "
            f"on {m} signal-absent and {n} signal-present cases"
        )
    lines = _check_description(description)
    lines += ["NR: 1", f"N0: {m}", f"N1: {n}", f"NM: {len(names)}", BEGIN_DATA]
    lines += [f"truth,{case},{TRUTH_MODALITY},0" for case in absent_ids]
    lines += [f"truth,{case},{TRUTH_MODALITY},1" for case in present_ids]
    for modality in names:
        for ids, column in zip((absent_ids, present_ids), values[modality]):
            lines += [
                f"{reader},{case},{modality},{value!r}" for case, value in zip(ids, column.tolist())
            ]
    return atomic_write(path, ("\n".join(lines) + "\n").encode("ascii"))


@dataclass(frozen=True)
class IMRMCFile:
    """An iMRMC input file as parsed by :func:`read_imrmc`.

    ``header``: the lines before ``BEGIN DATA:`` (``title`` is the first, or ``""``);
    ``counts``: the ``N0``/``N1``/``NR``/``NM`` header values found (possibly none);
    ``truth``: case ID → 0 (signal-absent) or 1 (signal-present), in the file's order;
    ``observations``: the score rows as ``(reader, case, modality, score)``, in the file's order.
    """

    header: tuple[str, ...]
    counts: dict[str, int]
    truth: dict[str, int]
    observations: tuple[tuple[str, str, str, float], ...] = field(repr=False)

    @property
    def title(self) -> str:
        return self.header[0] if self.header else ""

    @property
    def readers(self) -> tuple[str, ...]:
        """The reader IDs, in order of first appearance."""
        return tuple(dict.fromkeys(row[0] for row in self.observations))

    @property
    def modalities(self) -> tuple[str, ...]:
        """The modality IDs, in order of first appearance."""
        return tuple(dict.fromkeys(row[2] for row in self.observations))

    @property
    def absent_cases(self) -> tuple[str, ...]:
        return tuple(case for case, truth in self.truth.items() if truth == 0)

    @property
    def present_cases(self) -> tuple[str, ...]:
        return tuple(case for case, truth in self.truth.items() if truth == 1)

    def mismatches(self) -> dict[str, tuple[int, int]]:
        """Header counts that differ from the data: key → (header, data), as iMRMC reports."""
        found = {
            "N0": len(self.absent_cases),
            "N1": len(self.present_cases),
            "NR": len(self.readers),
            "NM": len(self.modalities),
        }
        return {k: (v, found[k]) for k, v in self.counts.items() if v != found[k]}

    def scores(self, reader: str | None = None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """``{modality: (t_absent, t_present)}`` of one reader, cases in the truth rows' order.

        ``reader`` may be left out when the file has one reader. A case the reader did not
        score in a modality is left out of that modality's arrays.
        """
        readers = self.readers
        if reader is None:
            if len(readers) != 1:
                raise ValueError(f"the file has {len(readers)} readers {readers}; name one")
            reader = readers[0]
        elif reader not in readers:
            raise ValueError(f"reader {reader!r} is not in the file; its readers are {readers}")
        table: dict[str, dict[str, float]] = {m: {} for m in self.modalities}
        for who, case, modality, score in self.observations:
            if who == reader:
                table[modality][case] = score
        result = {}
        for modality, by_case in table.items():
            if not by_case:
                continue
            result[modality] = tuple(
                np.array([by_case[c] for c in cases if c in by_case], dtype=np.float64)
                for cases in (self.absent_cases, self.present_cases)
            )
        return result


def _java_line(line: str) -> str:
    """A line as iMRMC's reader keeps it: a trailing ``,,…`` or ``,`` dropped."""
    if line.endswith(",,"):
        line = line[: line.index(",,")]
    if line.endswith(","):
        line = line[:-1]
    return line


def read_imrmc(path: str | os.PathLike) -> IMRMCFile:
    """Parse the iMRMC input file ``path`` by the format's rules (module docstring).

    Raises ValueError, naming the line, for: no ``BEGIN DATA:`` line; a count key not at the
    start of its header line or without an integer; a line of one character; a data row without
    four comma-separated fields (or with more); a truth row whose score is not ``0`` or ``1``, or
    a second truth row of a case; a score row of a case without truth, a score that is not a
    finite number, or a second score of the same (reader, case, modality).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise ValueError(f"{path} is not a text file: {err}") from err
    raw = _LINE_BREAK.split(text)
    if raw and raw[-1] == "":  # the end of the last line, not an empty line
        raw.pop()
    for number, line in enumerate(raw, 1):
        if len(line) == 1:
            raise ValueError(f"{path}:{number}: a line of one character ({line!r}) stops iMRMC")
    lines = [_java_line(line) for line in raw]
    start = next((k for k, line in enumerate(lines) if line.upper().startswith(BEGIN_DATA)), None)
    if start is None:
        raise ValueError(f"{path} has no line beginning {BEGIN_DATA!r}: not an iMRMC input file")
    header = tuple(lines[:start])
    counts: dict[str, int] = {}
    for number, line in enumerate(header, 1):
        upper = line.upper()
        for key in HEADER_KEYS:
            if f"{key}:" not in upper:
                continue
            if not upper.startswith(f"{key}:") or not _INTEGER.fullmatch(line[3:]):
                raise ValueError(
                    f"{path}:{number}: a header line holding {key}: must be '{key}: <integer>'; "
                    f"got {line!r}"
                )
            counts[key] = int(line[3:])
    rows = []
    for number, line in enumerate(lines[start + 1 :], start + 2):
        fields = [_WHITESPACE.sub("", part) for part in line.split(",")]
        if len(fields) != 4:
            raise ValueError(
                f"{path}:{number}: a data row must be 'reader,case,modality,score' (4 fields); "
                f"got {len(fields)} in {line!r}"
            )
        rows.append((number, *fields))
    truth: dict[str, int] = {}
    for number, reader, case, _, score in rows:
        if reader not in TRUTH_READERS:
            continue
        if score not in ("0", "1"):
            raise ValueError(
                f"{path}:{number}: the truth of case {case!r} must be 0 or 1; got {score!r}"
            )
        if case in truth:
            raise ValueError(f"{path}:{number}: a second truth row for case {case!r}")
        truth[case] = int(score)
    observations = []
    seen: set[tuple[str, str, str]] = set()
    for number, reader, case, modality, score in rows:
        if reader in TRUTH_READERS:
            continue
        if case not in truth:
            raise ValueError(f"{path}:{number}: case {case!r} has no truth row")
        value = float(score) if _NUMBER.fullmatch(score) else float("nan")
        if not np.isfinite(value):
            raise ValueError(f"{path}:{number}: the score must be a finite number; got {score!r}")
        key = (reader, case, modality)
        if key in seen:
            raise ValueError(
                f"{path}:{number}: a second score of case {case!r} by reader {reader!r} in "
                f"modality {modality!r}"
            )
        seen.add(key)
        observations.append((reader, case, modality, value))
    return IMRMCFile(header=header, counts=counts, truth=truth, observations=tuple(observations))
