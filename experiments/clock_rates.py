"""The engine's check of a stream's clock against its stated frame rate (engine/recognizer.py, RATE_SAMPLES,
RATE_SPAN and RATE_MISMATCH) on real clips sent at one rate and stated at another, and on clocks that jitter,
stand still, come in other units or arrive in bursts, and on frames lost.

A small model is trained on a few HDM05 clips (the check reads only the stream's seq, t and fps), and the first
frames of every HDM05 clip of actors mm and tr, resampled from 120 fps to the rate sent, are fed to a fresh
StreamRecognizer as a stream of their own.  Prints, per case, how many streams had the RATE_SKIP + RATE_SAMPLES
+ 1 frames the check takes (a shorter one is not judged; nor is one whose clock stands still) and how many the check counted in
rate_mismatches.

Run from the repository root: ``python experiments/clock_rates.py --data ../shared/data``.
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Callable

import numpy as np

from tabow.engine.recognizer import RATE_SAMPLES, RATE_SKIP, StreamRecognizer
from tabow.streamer.clip import Clip
from tabow.streamer.datasets import load_hdm05
from tabow.streamer.protocol import FrameMessage
from tabow.tools.training import TrainConfig, train_bundle

JUDGED = RATE_SKIP + RATE_SAMPLES + 1  # frames a stream's check takes
FRAMES = 2 * JUDGED  # of each clip


def resampled(clip: Clip, fps: float) -> np.ndarray:
    """The clip's first FRAMES frames at ``fps``, linearly interpolated."""
    x = np.arange(int((clip.n_frames - 1) / clip.fps * fps) + 1)[:FRAMES] * clip.fps / fps
    i0 = np.floor(x).astype(int)
    i1, w = np.minimum(i0 + 1, clip.n_frames - 1), (x - i0)[:, None, None]
    return ((1 - w) * clip.positions[i0] + w * clip.positions[i1]).astype(np.float32)


def count(bundle, clips: list[Clip], sent: float, stated: float,
          clock: Callable[[int, float], float] = lambda k, fps: k / fps,
          keep: Callable[[int, np.random.Generator], bool] = lambda k, rng: True) -> tuple[int, int]:
    """Streams of at least JUDGED frames and streams counted in rate_mismatches, each clip sent at ``sent`` fps
    stating ``stated``, frame k at ``clock(k, sent)``, only the frames ``keep`` keeps."""
    rng, judged, mismatches = np.random.default_rng(0), 0, 0
    for n, clip in enumerate(clips):
        recognizer = StreamRecognizer(bundle, stream=f"c{n}")
        kept = 0
        for k, joints in enumerate(resampled(clip, sent)):
            if keep(k, rng):
                kept += 1
                recognizer.process(FrameMessage(f"c{n}", k, clock(k, sent), clip.layout, joints, stated))
        judged += kept >= JUDGED
        mismatches += recognizer.counters.rate_mismatches
    return judged, mismatches


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="folder holding hdm05/")
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    hdm = load_hdm05(f"{args.data}/hdm05")
    bundle = train_bundle(hdm[::20], TrainConfig(n_words=32, calibrate_null=False))
    clips = [c for c in hdm if c.subject in ("mm", "tr")]
    cases: list[tuple[str, float, float, dict]] = [
        (f"sent {sent:g} fps, stated {stated:g}", sent, stated, {})
        for sent, stated in ((30, 30), (60, 60), (120, 120), (15, 15), (36, 30), (24, 30), (40, 30), (22, 30),
                             (60, 30), (120, 30), (15, 30), (30, 60), (30, 120), (30, 15))]
    cases += [
        ("30 fps, t jittered by N(0, 8 ms)", 30, 30, dict(clock=lambda k, f: k / f + np.random.default_rng(k)
                                                           .normal(0, 0.008))),
        ("30 fps, t jittered by N(0, 15 ms)", 30, 30, dict(clock=lambda k, f: k / f + np.random.default_rng(k)
                                                            .normal(0, 0.015))),
        ("30 fps, t stamped as frames arrive, 5 a burst", 30, 30, dict(clock=lambda k, f: (k // 5) * 5 / f
                                                                        + 0.001 * (k % 5))),
        ("30 fps, t paused 10 s at frame 15", 30, 30, dict(clock=lambda k, f: k / f + 10.0 * (k >= 15))),
        ("30 fps, t stamped as frames arrive, 15 a burst", 30, 30, dict(clock=lambda k, f: (k // 15) * 15 / f
                                                                         + 0.001 * (k % 15))),
        ("30 fps, its first 12 frames at 10 fps", 30, 30, dict(clock=lambda k, f: k / 10 if k < 12
                                                                 else 1.2 + (k - 12) / f)),
        ("30 fps, t paused 10 s at frames 40 and 55", 30, 30, dict(clock=lambda k, f: k / f + 10.0 * (k >= 40)
                                                                     + 10.0 * (k >= 55))),
        ("30 fps, t standing still", 30, 30, dict(clock=lambda k, f: 5.0)),
        ("30 fps, t in milliseconds", 30, 30, dict(clock=lambda k, f: 1e3 * k / f)),
        ("30 fps, t in epoch nanoseconds", 30, 30, dict(clock=lambda k, f: 1.7e18 + 1e9 * k / f)),
        ("30 fps, t in epoch seconds as float32", 30, 30,
         dict(clock=lambda k, f: float(np.float32(1.7e9 + k / f)))),
        ("60 fps, every 2nd frame lost", 60, 60, dict(keep=lambda k, rng: k % 2 == 0)),
        ("60 fps, half the frames lost at random", 60, 60, dict(keep=lambda k, rng: rng.random() >= 0.5)),
    ]
    for name, sent, stated, kwargs in cases:
        judged, mismatches = count(bundle, clips, sent, stated, **kwargs)
        print(f"{name:48s} streams {len(clips):4d} long enough {judged:4d} counted in rate_mismatches {mismatches:4d}",
              flush=True)


if __name__ == "__main__":
    main()
