"""The benchmarks' machine: eight drives made from the three example profiles, and their frames.

Node ids 1-8 cycle through the x, y and z example drives (three sizes), each
on its own trajectory preset (x cnc, y ramps, z reversal), so the mix has
drives cruising, ramping, reversing and at rest.

The frames are the project's own simulation (``simulation.FrameSource``):
one block of ``BLOCK_STEPS`` steps, simulated once and cached outside the
repository (simulating and encoding with cantools runs at a few thousand
frames per second).  Longer streams repeat the block, each repeat shifted in
time by the block's length plus a gap of ``GAP_STEPS`` steps: a gap the
daemon treats as such (no step is assembled across it, the detectors start
afresh), so a repeat's jump back in speed and angle is no fault.
"""

from __future__ import annotations

import os
import pickle
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

from dcdiag_daemon.alarms import AlarmSender
from dcdiag_daemon.codec import DEFAULT_NODE_ID, SHIPPED_DRIVES
from dcdiag_daemon.core.profile import DriveProfile
from dcdiag_daemon.engine import Engine
from dcdiag_daemon.freeze.recorder import FreezeRecorder
from dcdiag_daemon.freeze.store import FreezeStore
from dcdiag_daemon.pipeline import Pipeline
from dcdiag_daemon.profiles import load_profiles
from dcdiag_daemon.simulated_frames import Frame, FrameSource, SimulatedDrive

N_DRIVES = 8
SEED = 8
TRAJECTORIES = {"x-axis": "cnc", "y-axis": "ramps", "z-axis": "reversal"}
BLOCK_STEPS = 3000  # 3 s of 1 ms steps: 17 frames a step (SYNC and two PDOs per drive), 51,000 frames
GAP_STEPS = 2  # between repeats of the block: more than the 1.5 steps that break continuity
CACHE = Path(os.environ.get("DCDIAG_BENCH_CACHE", Path.home() / ".cache" / "dcdiag-bench"))
FORMAT = 1  # bump when the frames generated here change, so that stale caches are not used


def eight_drives(**changes) -> list[DriveProfile]:
    """Node ids 1-8 over the example drives; ``changes`` replace fields of every profile."""
    examples = sorted(load_profiles([SHIPPED_DRIVES]), key=lambda p: p.node_id)
    profiles = []
    for i in range(N_DRIVES):
        base = examples[i % len(examples)]
        node = i + 1
        fields = {"trajectory": TRAJECTORIES[base.name], **changes}
        profiles.append(replace(base, name=f"{base.name}-{node}", node_id=node,
                                frames=replace(base.frames, id_offset=node), **fields))
    return profiles


def engine(profiles, start: float = 0.0, freeze_dir: str | None = None) -> Engine:
    """The daemon's event engine on ``profiles``, its alarm frames going nowhere (listen-only);
    with ``freeze_dir``, keeping freeze frames there as the daemon does (its default bounds)."""
    pipeline = Pipeline(profiles, start)
    freeze = None
    if freeze_dir is not None:
        store = FreezeStore(freeze_dir)
        store.start()
        freeze = FreezeRecorder(store, profiles, pipeline.decoder)
    return Engine(pipeline, AlarmSender(None, DEFAULT_NODE_ID), "bench", None, start, freeze=freeze)


STORM_AT, STORM_SILENCE = 1.0, 0.1  # s into each repeat of the block, and how long a drive is silent then


def storm(frames: Iterator[Frame]) -> Iterator[Frame]:
    """A fault storm: in each repeat of the block (every 3 s) one drive, the next each time, sends
    nothing for ``STORM_SILENCE`` s while SYNC goes on: "no data" raised, and cleared, every 3 s."""
    period = (BLOCK_STEPS + GAP_STEPS) * 1e-3
    for frame in frames:
        t, can_id = frame[0], frame[1]
        repeat, into = divmod(t, period)
        if STORM_AT <= into < STORM_AT + STORM_SILENCE and can_id & 0x7F == int(repeat) % N_DRIVES + 1 \
                and can_id & ~0x7F in (0x180, 0x280):
            continue
        yield frame


def cache_path(name: str) -> Path:
    CACHE.mkdir(parents=True, exist_ok=True)
    return CACHE / f"v{FORMAT}-{name}"


def block() -> list[Frame]:
    """(t, can_id, data, is_extended) of the block's frames from t = 0, simulated once and cached."""
    path = cache_path(f"block-{BLOCK_STEPS}.pickle")
    if path.exists():
        with path.open("rb") as f:
            return pickle.load(f)
    profiles = eight_drives()
    source = FrameSource([SimulatedDrive(p) for p in profiles], SEED, horizon=BLOCK_STEPS * profiles[0].step)
    frames = source.chunk(BLOCK_STEPS)
    tmp = path.with_suffix(".tmp")
    with tmp.open("wb") as f:
        pickle.dump(frames, f, protocol=pickle.HIGHEST_PROTOCOL)
    tmp.replace(path)
    return frames


def stream(n_frames: int, t0: float = 0.0) -> Iterator[Frame]:
    """``n_frames`` frames: the block over and over, each repeat after a gap."""
    frames = block()
    period = (BLOCK_STEPS + GAP_STEPS) * 1e-3
    repeat = 0
    while n_frames > 0:
        shift = t0 + repeat * period
        for t, can_id, data, extended in frames[:n_frames]:
            yield t + shift, can_id, data, extended
        n_frames -= len(frames)
        repeat += 1
