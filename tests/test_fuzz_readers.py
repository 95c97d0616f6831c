"""Property-based fuzzing of the wire decoder and every file reader.

Random and mutated inputs (mutations of real dataset files and of real
encoded messages) must either decode into a well-formed record or raise the
reader's own error type: never another exception, a hang or a huge
allocation (the address space is capped while a reader runs).
"""

from __future__ import annotations

import lzma

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from engine_support import generated_stream, small_bundle
from c3d_writer import INTEL, MIPS, write_c3d
from fuzzing import allocation_cap, mutated
from tabow.engine.frame_path import FramePath
from tabow.models.bundle import BundleError, ModelBundle
from tabow.streamer.acclaim import parse_asf, read_asf_amc
from tabow.streamer.c3d import read_c3d
from tabow.streamer.clip import Clip, load_clip, save_clip
from tabow.streamer.errors import FormatError
from tabow.streamer.marker_skeleton import marker_clip
from tabow.streamer.msr_action3d import read_msr_action3d
from tabow.streamer.msrc12 import read_msrc12_csv, read_tagstream
from tabow.streamer.protocol import (
    EndOfStream, FrameMessage, HealthMessage, ProtocolError, ResultMessage, decode, encode,
)

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
FEW = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def head_lines(data: bytes, n: int) -> bytes:
    return b"\n".join(data.split(b"\n")[:n]) + b"\n"


def outcome(read, error=FormatError):
    """Run one reader under the allocation cap; its result, or None when it refused with ``error``."""
    with allocation_cap():
        try:
            return read()
        except error as exc:
            assert str(exc), "an error must say what is wrong"
            return None


# -- wire protocol ---------------------------------------------------------------------------------

def _messages() -> list[bytes]:
    rng = np.random.default_rng(0)
    return [encode(m) for m in (
        FrameMessage("cam/0", 7, 0.25, "kinect-v1", rng.normal(size=(20, 3)).astype(np.float32), 30.0,
                     conf=np.full(20, 0.5, np.float32)),
        EndOfStream("cam/0", 8),
        ResultMessage("cam/0", 7, 0.25, "squat", 0.8, [{"label": "squat", "score": 0.7}], (1, 7),
                      [{"clip": "c1", "label": "squat", "chi2": 0.1}], 3.0, "start"),
        HealthMessage({"frames": 3, "invalid_reasons": {"shape": 1}}),
    )]


WIRE_SEEDS = _messages()
FIELDS = ["v", "stream", "seq", "t", "layout", "joints", "conf", "fps", "eos", "label", "confidence", "scores",
          "window", "neighbors", "latency_ms", "event", "counters"]
VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-2**63, 2**64 - 1) | st.floats() | st.text(max_size=20)
    | st.binary(max_size=300) | st.sampled_from(["kinect-v1", "coco-17", "cam/0", "start"]),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12,
)


def check_decoded(data: bytes) -> None:
    try:
        msg = decode(data)
    except ProtocolError as exc:
        assert exc.reason
        return
    assert isinstance(msg, (FrameMessage, EndOfStream, ResultMessage, HealthMessage))
    if isinstance(msg, FrameMessage):
        assert msg.joints.dtype == np.float32 and msg.joints.ndim == 2 and msg.joints.shape[1] == 3
        assert not np.isinf(msg.joints).any() and 0 < msg.fps and msg.seq >= 0


@FUZZ
@given(st.binary(max_size=2000))
def test_decoder_on_random_bytes(data):
    check_decoded(data)


@FUZZ
@given(st.data())
def test_decoder_on_mutated_messages(data):
    seed = data.draw(st.sampled_from(WIRE_SEEDS))
    check_decoded(data.draw(mutated(seed, max_ops=3)))


@FUZZ
@given(st.sampled_from(["frame.cam/0", "result.cam/0", "health", "frame.x"]),
       st.dictionaries(st.sampled_from(FIELDS), VALUES, max_size=12))
def test_decoder_on_random_maps(topic, payload):
    payload.setdefault("v", 1)
    check_decoded(topic.encode() + b" " + msgpack.packb(payload, use_bin_type=True))


def test_decoder_refuses_oversized_declarations_without_allocating():
    # A bin header claiming 2 GiB followed by nothing.
    check_decoded(b"frame.x \x81\xa6joints\xc6\x7f\xff\xff\xff")
    with pytest.raises(ProtocolError, match="too-large"):
        decode(b"frame.x " + b"\0" * (2 << 20))


# -- text readers ----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz")


@pytest.fixture(scope="module")
def acclaim_seeds(hdm05_sample_dir):
    asf = (hdm05_sample_dir / "HDM_dg.asf").read_bytes()
    amc = next(hdm05_sample_dir.glob("*.amc")).read_bytes()
    # Header and the first three frames: 31 lines a frame.
    return asf, head_lines(amc, 3 + 3 * 31)


@FEW
@given(st.data())
def test_asf_reader_on_mutated_files(acclaim_seeds, work, data):
    path = work / "fuzz.asf"
    path.write_bytes(data.draw(mutated(acclaim_seeds[0])))
    skeleton = outcome(lambda: parse_asf(path))
    if skeleton is not None:
        assert skeleton.bones
        for bone in skeleton.bones.values():
            assert np.isfinite(bone.direction).all() and np.isfinite(bone.length) and np.isfinite(bone.axis).all()


@FEW
@given(st.data())
def test_amc_reader_on_mutated_files(acclaim_seeds, work, data):
    asf, amc = work / "seed.asf", work / "fuzz.amc"
    asf.write_bytes(acclaim_seeds[0])
    amc.write_bytes(data.draw(mutated(acclaim_seeds[1])))
    clip = outcome(lambda: read_asf_amc(asf, amc))
    if clip is not None:
        assert clip.positions.shape[1:] == (31, 3) and clip.n_frames >= 1


@pytest.fixture(scope="module")
def msr_seed(msr_dir):
    return head_lines(sorted(msr_dir.glob("*_skeleton3D.txt"))[0].read_bytes(), 60)


@FUZZ
@given(st.data())
def test_msr_reader_on_mutated_files(msr_seed, work, data):
    path = work / "fuzz_skeleton3D.txt"
    path.write_bytes(data.draw(mutated(msr_seed)))
    clip = outcome(lambda: read_msr_action3d(path))
    if clip is not None:
        assert clip.positions.shape[1:] == (20, 3) and len(clip.valid) == clip.n_frames


@pytest.fixture(scope="module")
def msrc12_seeds(msrc12_dir):
    csv = sorted(msrc12_dir.glob("*.csv.xz"))[0]
    with lzma.open(csv) as f:
        rows = b"".join(f.readline() for _ in range(4))
    return rows, csv.with_name(csv.name.replace(".csv.xz", ".tagstream")).read_bytes()


@FUZZ
@given(st.data(), st.booleans())
def test_msrc12_csv_reader_on_mutated_files(msrc12_seeds, work, data, compress):
    raw = data.draw(mutated(msrc12_seeds[0]))
    path = work / ("fuzz.csv.xz" if compress else "fuzz.csv")
    # A compressed file is mutated after compression too, so the xz layer is fuzzed as well.
    path.write_bytes(data.draw(mutated(lzma.compress(raw), max_ops=1)) if compress else raw)
    result = outcome(lambda: read_msrc12_csv(path))
    if result is not None:
        clip, times = result
        assert clip.positions.shape[1:] == (20, 3) and np.all(np.diff(times) > 0) and np.isfinite(clip.fps)


@FUZZ
@given(st.data())
def test_tagstream_reader_on_mutated_files(msrc12_seeds, work, data):
    path = work / "fuzz.tagstream"
    path.write_bytes(data.draw(mutated(msrc12_seeds[1])))
    points = outcome(lambda: read_tagstream(path))
    if points is not None:
        assert all(1 <= len(str(p.gesture)) and np.isfinite(p.time_s) for p in points)


# -- C3D marker files --------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def c3d_seeds(hdm05_sample_dir, work):
    """Three frames of HDM05's C3D take rewritten small, as Intel floats and as big-endian integers, so that
    mutations land in the header and parameters as often as in the frames."""
    markers = read_c3d(hdm05_sample_dir / "HDM_dg_06-03_03_120.c3d")
    points, residuals = markers.points[:3] * 1000.0, np.zeros((3, len(markers.labels)))
    return [write_c3d(work / f"seed{k}.c3d", points, residuals, list(markers.labels), processor=processor,
                      scale=scale, analog=2).read_bytes()
            for k, (processor, scale) in enumerate([(INTEL, -0.1), (MIPS, 0.1)])]


@FUZZ
@given(st.data())
def test_c3d_reader_on_mutated_files(c3d_seeds, work, data):
    path = work / "fuzz.c3d"
    path.write_bytes(data.draw(mutated(data.draw(st.sampled_from(c3d_seeds)))))
    markers = outcome(lambda: read_c3d(path))
    if markers is not None:
        assert markers.points.shape == (*markers.seen.shape, 3) and len(markers.labels) == markers.seen.shape[1]
        assert np.isfinite(markers.points[markers.seen]).all() and markers.rate > 0
        clip = outcome(lambda: marker_clip(markers))
        if clip is not None:
            assert not np.isinf(clip.positions).any() and clip.positions.shape[1:] == (20, 3)
            assert (np.isfinite(clip.positions).all(axis=2).any(axis=1) == clip.valid).all()


# -- npz files: clip and model bundle ----------------------------------------------------------------

@pytest.fixture(scope="module")
def clip_seed(work):
    rng = np.random.default_rng(1)
    clip = Clip(rng.normal(size=(12, 20, 3)), 30.0, "kinect-v1", "squat", "s1",
                valid=rng.random(12) > 0.2, frame_labels=np.array(["squat"] * 12))
    path = work / "seed_clip.npz"
    save_clip(path, clip)
    return path.read_bytes()


@FUZZ
@given(st.data())
def test_clip_reader_on_mutated_files(clip_seed, work, data):
    path = work / "fuzz_clip.npz"
    path.write_bytes(data.draw(mutated(clip_seed, max_ops=2)))
    clip = outcome(lambda: load_clip(path))
    if clip is not None:
        assert clip.positions.dtype == np.float32 and clip.positions.shape[1:] == (20, 3)


def _filled(dtype: str, shape: tuple[int, ...], fill: float) -> np.ndarray:
    # NaN cast to an integer is whatever the platform makes of it; that value is the point, not a warning.
    with np.errstate(invalid="ignore"):
        return np.full(shape, fill).astype(dtype)


ARRAYS = st.builds(
    _filled,
    st.sampled_from(["<f4", "<f8", "<i8", "|b1", "<U5", "|S3"]),
    st.lists(st.integers(0, 4), max_size=3).map(tuple),
    st.sampled_from([0, 1, -1, 2.5, np.nan]),
)


@FUZZ
@given(st.dictionaries(st.sampled_from(["positions", "fps", "layout", "label", "subject", "valid",
                                         "frame_labels", "extra"]), ARRAYS, max_size=7))
def test_clip_reader_on_random_arrays(work, arrays):
    path = work / "random_clip.npz"
    np.savez(path, **arrays)
    outcome(lambda: load_clip(path))


@pytest.fixture(scope="module")
def bundle_seed(work):
    path = small_bundle().save(work / "seed_model.npz")
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    return path.read_bytes(), arrays


@FEW
@given(st.data())
def test_bundle_loader_on_mutated_files(bundle_seed, work, data):
    path = work / "fuzz_model.npz"
    path.write_bytes(data.draw(mutated(bundle_seed[0], max_ops=2)))
    bundle = outcome(lambda: ModelBundle.load(path), BundleError)
    if bundle is not None:
        assert bundle.n_words == small_bundle().n_words


@FUZZ
@given(st.data())
def test_bundle_loader_on_tampered_arrays(bundle_seed, work, data):
    arrays = dict(bundle_seed[1])
    for name in data.draw(st.lists(st.sampled_from(sorted(arrays)), min_size=1, max_size=3, unique=True)):
        arrays[name] = data.draw(ARRAYS)
    path = work / "tampered_model.npz"
    np.savez(path, **arrays)
    bundle = outcome(lambda: ModelBundle.load(path), BundleError)
    if bundle is not None:
        # A bundle that loads must run: refusal belongs at load time, not mid-stream.
        frame = generated_stream().positions[5]
        path = FramePath(bundle.frame_model())
        index = np.arange(path.n_input_joints, dtype=np.int64)
        assert 0 <= path.code(frame, index, path.new_state(), 30.0, 0.25) < bundle.n_words
        assert bundle.classifier.residuals(bundle.library.vectors[:1]).shape == (1, len(bundle.classes))


def test_the_allocation_cap_catches_a_huge_allocation():
    with allocation_cap(), pytest.raises(MemoryError):
        np.empty(4 << 30, dtype=np.uint8)
