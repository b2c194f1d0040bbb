"""Speed and size of the simulator's frames: render, encode, read (sequential and random).

Run: ``.venv/bin/python benchmarks/render_speed.py [SEQUENCE_DIR]``. Without a folder it
simulates the default sample (4 x 1024 x 1024, 240 frames, seed 7) into a temporary folder.
Prints render time per view, the size of the frames on disk as FFV1 .mkv and as PNG folders
(measured on the same frames), and frames/s when reading sequentially and in random order.
A measurement, not a test: it asserts nothing about timing.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from batbench.io import open_frames, open_sequence, write_image_folder, write_video
from batbench.sim import SimulationConfig, prepare, render_frame, simulate
from batbench.sim.render import frame_generators


def _read_speed(reader, order) -> float:
    start = time.perf_counter()
    for f in order:
        reader.read(int(f))
    return len(order) / (time.perf_counter() - start)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    tmp = tempfile.TemporaryDirectory()
    config = SimulationConfig()
    plan = prepare(config)
    # render speed (no I/O)
    gens = frame_generators(plan.render_seed, config.n_frames)
    n = 40
    start = time.perf_counter()
    for f in range(n):
        render_frame(plan.model, plan.flight.q[f], plan.rig, config=config.render, rng=gens[f])
    per_frame = (time.perf_counter() - start) / n
    print(f"render: {1e3 * per_frame / len(plan.rig):.1f} ms per {config.size[0]}x"
          f"{config.size[1]} view, {per_frame * config.n_frames:.1f} s for "
          f"{config.n_frames} frames x {len(plan.rig)} cameras")
    if argv:
        folder = Path(argv[0])
    else:
        start = time.perf_counter()
        folder = simulate(Path(tmp.name) / "sample", config)
        print(f"simulate (render + encode + verify + NetCDF): {time.perf_counter() - start:.1f} s")
    seq = open_sequence(folder)
    rng = np.random.default_rng(0)
    frames = seq.frames(0, range(seq.n_frames))
    on_disk = sum(f.stat().st_size for f in folder.rglob("*") if f.is_file())
    print(f"sequence folder: {on_disk / 1e6:.1f} MB ({seq.n_frames} frames x "
          f"{len(seq.camera_names)} cameras)")
    # camera 0's frames both ways: FFV1 video and PNG folder (level 9, filtered)
    mkv = Path(tmp.name) / "cam0.mkv"
    png = Path(tmp.name) / "cam0_png"
    start = time.perf_counter()
    write_video(mkv, frames, fps=seq.fps, verify=False)
    t_mkv = (time.perf_counter() - start) / seq.n_frames
    start = time.perf_counter()
    write_image_folder(png, frames, compression=9)
    t_png = (time.perf_counter() - start) / seq.n_frames
    png_size = sum(p.stat().st_size for p in png.iterdir())
    for label, path, size, t_write in (("FFV1 .mkv", mkv, mkv.stat().st_size, t_mkv),
                                       ("PNG folder", png, png_size, t_png)):
        reader = open_frames(path)
        seq_fps = _read_speed(reader, range(seq.n_frames))
        rand_fps = _read_speed(reader, rng.permutation(seq.n_frames))
        print(f"cam0 as {label}: {size / 1e6:.2f} MB ({size / seq.n_frames / 1e3:.1f} kB/frame), "
              f"write {1e3 * t_write:.0f} ms/frame; read {seq_fps:.0f} frames/s sequentially, "
              f"{rand_fps:.0f} frames/s in random order")
        reader.close()
    other = sum(p.stat().st_size for p in folder.iterdir() if p.suffix != ".mkv")
    print(f"rest of the folder (NetCDF, TOML): {other / 1e6:.2f} MB")
    tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
