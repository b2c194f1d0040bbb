"""Fuzz one video reader in a child process (run by ``test_fuzz_readers.py``).

Video readers end in C (libavcodec through OpenCV, numpy memory maps), where a damaged file
could crash or hang the interpreter; a child process lets the test see a crash as an exit
signal and a hang as a timeout instead of losing the whole test session. Before each case the
child writes what it is about to read to ``WORK_DIR/current_case.txt``, so that the parent can
name the input that crashed or hung.

Usage: ``python fuzz_video_child.py WORK_DIR N_EXAMPLES KIND=SEED_FILE ...``; one child
fuzzes every reader named (one interpreter start for all); after each it prints a JSON line
``{"reader": KIND=SEED_FILE, "cases": n, "named_errors": e, "read": r}``. ``KIND`` is
``cine``, ``mraw-header``, ``mraw-data`` or ``video``; for the MRAW kinds ``SEED_FILE`` is the
``.cih`` (its ``.mraw`` beside it), and the one of the two named by the kind is mutated.

A case passes when :func:`batbench.io.open_frames` either raises a
:class:`batbench.errors.BatbenchError`, or opens the file and then every frame reads as a
``(H, W)`` uint8 array of the reader's own size (or raises a named error). Mutations are
truncations and byte flips (half of the flips in the first 512 bytes, where the headers are).
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from batbench.errors import BatbenchError
from batbench.io import open_frames


@st.composite
def truncated_or_flipped(draw, data: bytes) -> bytes:
    """A truncation, 1-4 byte flips, or both, of ``data``."""
    b = bytearray(data)
    kind = draw(st.sampled_from(["truncate", "flip", "flip+truncate"]))
    if "flip" in kind:
        for _ in range(draw(st.integers(1, 4))):
            head = draw(st.booleans())
            pos = draw(st.integers(0, min(len(b), 512) - 1 if head else len(b) - 1))
            b[pos] = draw(st.integers(0, 255))
    if "truncate" in kind:
        del b[draw(st.integers(0, len(b) - 1)):]
    return bytes(b)


def read_all(path: Path) -> str:
    """``"read"`` when every frame reads as uint8 (H, W), ``"named"`` for a named error."""
    try:
        reader = open_frames(path)
        try:
            w, h = reader.size
            for i in range(len(reader)):
                image = reader.read(i)
                assert image.dtype == np.uint8 and image.shape == (h, w), \
                    (i, image.dtype, image.shape, reader.size)
        finally:
            reader.close()
    except BatbenchError:
        return "named"
    return "read"


def fuzz(kind: str, seed_file: Path, work: Path, n_examples: int) -> dict:
    """Run ``n_examples`` mutations of one reader's seed file; the outcome counts."""
    work.mkdir(parents=True, exist_ok=True)
    if kind.startswith("mraw"):
        for suffix in (".cih", ".mraw"):
            shutil.copy(seed_file.with_suffix(suffix), work / f"f{suffix}")
        opened = work / "f.cih"
        target = opened if kind == "mraw-header" else work / "f.mraw"
        seed = seed_file.with_suffix(target.suffix).read_bytes()
    else:
        opened = target = work / f"f{seed_file.suffix}"
        seed = seed_file.read_bytes()
    assert read_all(seed_file) == "read", f"the seed {seed_file} itself does not read"
    outcomes = []
    log = work.parent / "current_case.txt"

    @settings(max_examples=n_examples, deadline=None, derandomize=True, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(data=truncated_or_flipped(seed))
    def run(data):
        diff = [i for i in range(min(len(data), len(seed))) if data[i] != seed[i]]
        log.write_text(f"{kind} {seed_file.name}: {len(data)} of {len(seed)} bytes, changed "
                       f"at {diff[:8]}\n")
        target.write_bytes(data)
        outcomes.append(read_all(opened))

    run()
    return {"cases": len(outcomes), "named_errors": outcomes.count("named"),
            "read": outcomes.count("read")}


def main(argv):
    work, n_examples = Path(argv[0]), int(argv[1])
    for k, reader in enumerate(argv[2:]):
        kind, seed_file = reader.split("=", 1)
        counts = fuzz(kind, Path(seed_file), work / str(k), n_examples)
        print(json.dumps({"reader": reader, **counts}), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
