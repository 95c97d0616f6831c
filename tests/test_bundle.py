"""The model bundle: exact round trip, and refusal of truncated, tampered and foreign files."""

from __future__ import annotations

import json
import subprocess
import sys
import tracemalloc
import warnings
import zipfile
from dataclasses import replace

import numpy as np
import pytest

from tabow.engine.frame_path import FramePath
from tabow.engine.live_model import LiveModel
from tabow.models.bundle import BundleError, ModelBundle
from tabow.models.bundle_file import FEATURIZER_PARAMS, MAX_BUNDLE_BYTES
from tabow.models.codebook import Codebook
from tabow.models.frames import FrameFeaturizer
from tabow.models.serving import ServingSettings
from tabow.streamer.generated import MotionGenerator
from tabow.tools.model_summary import summary
from tabow.tools.training import TrainConfig, train_bundle


# The live engine's loader reads the same file and must refuse the same things.
BOTH_LOADERS = pytest.mark.parametrize("load", [ModelBundle.load, LiveModel.load], ids=["bundle", "live"])
# And so must tabow inspect (the library's loader is also tabow eval --model's; the live one, tabow serve's).
EVERY_CONSUMER = pytest.mark.parametrize("load", [ModelBundle.load, LiveModel.load, summary],
                                         ids=["bundle", "live", "inspect"])


def _trained(**options) -> ModelBundle:
    """A small bundle trained on generated motion; ``options`` go to the TrainConfig."""
    clips = MotionGenerator(seed=3).library(n_per_class=3, n_subjects=2)
    config = TrainConfig(n_words=12, n_components=8, window_lengths_s=(1.0,), window_hop_s=1.0, **options)
    config.dnpdl = {"max_iter": 3}
    return train_bundle(clips, config)


@pytest.fixture(scope="module")
def bundle() -> ModelBundle:
    return _trained()


@pytest.fixture(scope="module")
def saved(bundle, tmp_path_factory):
    return bundle.save(tmp_path_factory.mktemp("bundle") / "model.npz")


def test_round_trip_is_exact(bundle, saved):
    loaded = ModelBundle.load(saved)
    clip = MotionGenerator(seed=9).clip("squat")
    before = bundle.featurizer.transform_clip(clip)
    after = loaded.featurizer.transform_clip(clip)
    np.testing.assert_array_equal(before, after)
    assert loaded.featurizer.velocity and loaded.featurizer.standardize
    codes = bundle.codebook.predict(before)
    np.testing.assert_array_equal(codes, loaded.codebook.predict(after))
    live = FramePath(loaded.frame_model())
    state, index = live.new_state(), np.arange(20, dtype=np.int64)
    assert [live.code(clip.positions[t], index, state, clip.fps, 0.25) for t in range(6)] == codes[:6].tolist()
    np.testing.assert_array_equal(bundle.classifier.residuals(bundle.library.vectors),
                                  loaded.classifier.residuals(loaded.library.vectors))
    np.testing.assert_array_equal(bundle.library.clip_ids, loaded.library.clip_ids)
    assert loaded.null_threshold == bundle.null_threshold
    assert loaded.still_threshold == bundle.still_threshold and bundle.still_threshold > 0
    assert loaded.window_lengths_s == bundle.window_lengths_s
    assert loaded.input_layout == "kinect-v1"
    assert loaded.metadata["training_data"]["clips"] == len(bundle.library)


def _rewrite(src, dst, change):
    """Copy an npz, letting ``change(name, array)`` return a replacement (or None to drop it)."""
    with np.load(src, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    out = {}
    for name, value in arrays.items():
        new = change(name, value)
        if new is not None:
            out[name] = new
    np.savez(dst, **out)
    return dst


@BOTH_LOADERS
def test_truncated_file_is_refused(saved, tmp_path, load):
    broken = tmp_path / "cut.npz"
    broken.write_bytes(saved.read_bytes()[: saved.stat().st_size // 2])
    with pytest.raises(BundleError, match="cut.npz.*unreadable"):
        load(broken)


@BOTH_LOADERS
@pytest.mark.parametrize("version", [99, True, "1"])
def test_other_version_is_refused(saved, tmp_path, load, version):
    with pytest.raises(BundleError, match=f"version {version!r}, this tabow reads version 1"):
        load(_rewrite(saved, tmp_path / "other.npz", _with_meta("format_version", version)))


@BOTH_LOADERS
def test_missing_array_is_named(saved, tmp_path, load):
    path = _rewrite(saved, tmp_path / "lacking.npz", lambda n, v: None if n == "codebook.centers" else v)
    with pytest.raises(BundleError, match="codebook.centers"):
        load(path)


@BOTH_LOADERS
def test_tampered_shape_is_named(saved, tmp_path, load):
    path = _rewrite(saved, tmp_path / "shape.npz",
                    lambda n, v: v[:-1] if n == "codebook.centers" else v)
    with pytest.raises(BundleError, match=f"^{path}: array codebook.centers has shape"):
        load(path)


@BOTH_LOADERS
def test_metadata_that_is_not_json_is_named_so(saved, tmp_path, load):
    path = _rewrite(saved, tmp_path / "json.npz", lambda n, v: np.str_(str(v)[:-5]) if n == "metadata" else v)
    with pytest.raises(BundleError, match=f"^{path}: model bundle metadata is not JSON: "):
        load(path)


@BOTH_LOADERS
@pytest.mark.parametrize("value", [float("inf"), 128.5, "128", 0])
def test_a_word_count_that_is_no_whole_number_is_named(saved, tmp_path, load, value):
    with pytest.raises(BundleError, match=f"n_words is {value!r}; expected a whole number >= 1"):
        load(_rewrite(saved, tmp_path / "words.npz", _with_meta("n_words", value)))


@BOTH_LOADERS
def test_a_feature_scale_of_zero_is_named(saved, tmp_path, load):
    path = _rewrite(saved, tmp_path / "scale.npz", lambda n, v: np.zeros_like(v) if n == "features.scale" else v)
    with pytest.raises(BundleError, match=f"^{path}: array features.scale holds a scale that is not positive"):
        load(path)


@BOTH_LOADERS
def test_metadata_nested_past_any_bundles_is_named_so(saved, tmp_path, load):
    deep = np.str_("[" * 100_000 + "]" * 100_000)
    with pytest.raises(BundleError, match="metadata nests too deep"):
        load(_rewrite(saved, tmp_path / "deep.npz", lambda n, v: deep if n == "metadata" else v))


@BOTH_LOADERS
def test_nan_is_refused(saved, tmp_path, load):
    def poison(name, value):
        if name == "classifier.dictionary":
            value = value.copy()
            value[0, 0] = np.nan
        return value

    with pytest.raises(BundleError, match="classifier.dictionary holds NaN"):
        load(_rewrite(saved, tmp_path / "nan.npz", poison))


def _with_meta(key, value):
    def change(name, array):
        if name != "metadata":
            return array
        meta = json.loads(str(array))
        if value is None:
            meta.pop(key)
        else:
            meta[key] = value
        return np.str_(json.dumps(meta))
    return change


@BOTH_LOADERS
@pytest.mark.parametrize("key", ["still_threshold", "null_threshold"])
@pytest.mark.parametrize("value", [-0.1, float("nan"), "high"])
def test_a_bad_threshold_is_named(saved, tmp_path, load, key, value):
    with pytest.raises(BundleError, match=f"bad.npz.*{key} is"):
        load(_rewrite(saved, tmp_path / "bad.npz", _with_meta(key, value)))


@BOTH_LOADERS
@pytest.mark.parametrize("key, value", [
    ("window_lengths_s", [-1.0]), ("window_lengths_s", []), ("window_lengths_s", [1.0, "2"]),
    ("window_lengths_s", 1.0), ("fps", 0), ("fps", float("inf")), ("fps", True), ("fps", 5000),
    ("adjacency", "none"), ("tau", 0), ("tau", "0.1"), ("omega", -1), ("input_power", -1), ("input_power", True),
    ("featurizer_params", [])])
def test_bad_windows_frame_rate_adjacency_or_decision_parameter_is_named(saved, tmp_path, load, key, value):
    with pytest.raises(BundleError, match=f"bad.npz.*{key} is"):
        load(_rewrite(saved, tmp_path / "bad.npz", _with_meta(key, value)))


@BOTH_LOADERS
@pytest.mark.parametrize("key", ["tau", "adjacency", "featurizer_params"])
def test_missing_metadata_is_named(saved, tmp_path, load, key):
    with pytest.raises(BundleError, match=f"bad.npz: model bundle metadata lacks {key}$"):
        load(_rewrite(saved, tmp_path / "bad.npz", _with_meta(key, None)))


@BOTH_LOADERS
@pytest.mark.parametrize("layout, problem", [("kinect-v9", "no mapping from layout 'kinect-v9'"),
                                             ("coco-17", "no mapping from layout 'coco-17' to 'kinect-v1'")])
def test_an_input_layout_that_cannot_reach_the_features_layout_is_named(saved, tmp_path, load, layout, problem):
    with pytest.raises(BundleError, match=f"bad.npz.*{problem}"):
        load(_rewrite(saved, tmp_path / "bad.npz", _with_meta("input_layout", layout)))


@BOTH_LOADERS
def test_a_bundle_from_before_the_stillness_threshold_never_calls_a_body_still(saved, tmp_path, load):
    older = load(_rewrite(saved, tmp_path / "older.npz", _with_meta("still_threshold", None)))
    assert older.still_threshold is None


@BOTH_LOADERS
def test_null_classes_round_trip_and_older_bundles_have_none(bundle, saved, tmp_path, load):
    name = str(bundle.classes[0])
    assert load(replace(bundle, null_classes=(name,)).save(tmp_path / "null.npz")).null_classes == (name,)
    assert load(saved).null_classes == ()
    assert load(_rewrite(saved, tmp_path / "older.npz", _with_meta("null_classes", None))).null_classes == ()


@BOTH_LOADERS
@pytest.mark.parametrize("value, problem", [(["no such class"], "not classes of the model"),
                                            ("background", "expected a list"), ([3], "expected a list")])
def test_bad_null_classes_are_named(saved, tmp_path, load, value, problem):
    with pytest.raises(BundleError, match=f"bad.npz.*null_classes.*{problem}"):
        load(_rewrite(saved, tmp_path / "bad.npz", _with_meta("null_classes", value)))


@BOTH_LOADERS
def test_the_exact_solves_budget_round_trips_and_older_bundles_have_the_default(bundle, saved, tmp_path, load):
    # Served with code_iter None, a model trained at 20 steps decided at 500 once loaded.
    budget = replace(bundle, classifier=replace(bundle.classifier, max_iter=20, tol=1e-5))
    loaded = load(budget.save(tmp_path / "budget.npz")).classifier
    assert (loaded.max_iter, loaded.tol) == (20, 1e-5)
    older = load(_rewrite(saved, tmp_path / "older.npz", _with_meta("code_max_iter", None))).classifier
    assert older.max_iter == 500


SERVED = ServingSettings(decision_rate_hz=30.0, enter=1, exit=12, code_iter=30, neighbor_veto=True,
                         concentration_power=0.0, null_threshold=0.25)


@BOTH_LOADERS
def test_serving_settings_round_trip_and_older_bundles_have_none(bundle, saved, tmp_path, load):
    assert load(replace(bundle, serving=SERVED).save(tmp_path / "served.npz")).serving == SERVED
    assert load(saved).serving == ServingSettings()
    assert load(_rewrite(saved, tmp_path / "older.npz", _with_meta("serving", None))).serving == ServingSettings()


def test_training_writes_the_configs_serving_settings(tmp_path):
    trained = _trained(serving=ServingSettings(decision_rate_hz=30.0, enter=1))
    assert LiveModel.load(trained.save(tmp_path / "m.npz")).serving == ServingSettings(decision_rate_hz=30.0, enter=1)
    assert trained.metadata["config"]["serving"] == {"decision_rate_hz": 30.0, "enter": 1, "exit": None,
                                                     "code_iter": None, "neighbor_veto": None,
                                                     "concentration_power": None, "null_threshold": None,
                                                     "end_actions": None, "window_length_power": None}


@BOTH_LOADERS
@pytest.mark.parametrize("value, problem", [({"enter": 0}, "enter is 0; expected a whole number >= 1"),
                                            ({"exit": 2.5}, "exit is 2.5"),
                                            ({"decision_rate_hz": -10}, "decision_rate_hz is -10"),
                                            ({"neighbor_veto": 1}, "neighbor_veto is 1; expected true or false"),
                                            ({"null_threshold": "low"}, "null_threshold is 'low'"),
                                            ({"end_actions": "Bow"}, "end_actions is 'Bow'; expected a list"),
                                            ({"decision_rate": 30}, r"unknown settings \['decision_rate'\]"),
                                            ([30, 1, 12], "expected an object")])
def test_bad_serving_settings_are_named(saved, tmp_path, load, value, problem):
    with pytest.raises(BundleError, match=f"bad.npz.*{problem}"):
        load(_rewrite(saved, tmp_path / "bad.npz", _with_meta("serving", value)))


@BOTH_LOADERS
def test_pickled_object_array_is_refused(saved, tmp_path, load):
    path = _rewrite(saved, tmp_path / "pickle.npz",
                    lambda n, v: np.array([{"evil": 1}], dtype=object) if n == "library.labels" else v)
    with pytest.raises(BundleError):
        load(path)


@BOTH_LOADERS
def test_not_a_bundle(tmp_path, load):
    # A clip or a recording given for a model is said to be one, as tabow replay says a model given to it is.
    path = tmp_path / "clip.npz"
    np.savez(path, positions=np.zeros((2, 20, 3)))
    with pytest.raises(BundleError, match=f"^{path}: a clip file, not a model bundle \\(tabow replay plays it; "):
        load(path)
    np.savez(tmp_path / "session.npz", format=np.str_("tabow-recording"))
    with pytest.raises(BundleError, match="session.npz: a recording, not a model bundle \\(tabow replay plays it; "):
        load(tmp_path / "session.npz")
    np.savez(tmp_path / "weights.npz", w=np.ones(3))
    with pytest.raises(BundleError, match="weights.npz: not a tabow model bundle \\(no metadata entry\\)$"):
        load(tmp_path / "weights.npz")
    zipped = tmp_path / "junk.npz"
    with zipfile.ZipFile(zipped, "w") as z:
        z.writestr("metadata.npy", b"not numpy")
    with pytest.raises(BundleError):
        load(zipped)


@BOTH_LOADERS
def test_wrong_dtype_is_named(saved, tmp_path, load):
    path = _rewrite(saved, tmp_path / "dtype.npz",
                    lambda n, v: v.astype(str) if n == "codebook.centers" else v)
    with pytest.raises(BundleError, match="codebook.centers is 2-d <U.*expected 2-d of kind 'f'"):
        load(path)


@BOTH_LOADERS
def test_corrupt_compressed_data_is_refused(saved, tmp_path, load):
    data = bytearray(saved.read_bytes())
    data[len(data) // 3: len(data) // 3 + 64] = bytes(64)
    broken = tmp_path / "corrupt.npz"
    broken.write_bytes(bytes(data))
    with pytest.raises(BundleError, match="corrupt.npz"):
        load(broken)


@pytest.fixture(scope="module")
def options_bundle() -> ModelBundle:
    """A bundle trained with the features beyond the paper: the body-frame block and a velocity span."""
    return _trained(body_components=3, velocity_span_s=0.2)


@pytest.fixture(scope="module")
def options_saved(options_bundle, tmp_path_factory):
    return options_bundle.save(tmp_path_factory.mktemp("bundle") / "options.npz")


def test_body_block_and_velocity_span_round_trip_and_code_live(options_bundle, options_saved):
    loaded = ModelBundle.load(options_saved)
    params = loaded.featurizer.get_params()
    assert params["body_components"] == 3 and params["velocity_span_s"] == 0.2
    assert loaded.metadata["config"]["body_components"] == 3 and loaded.metadata["config"]["velocity_span_s"] == 0.2
    clip = MotionGenerator(seed=9).clip("squat")
    features = loaded.featurizer.transform_clip(clip)
    np.testing.assert_array_equal(features, options_bundle.featurizer.transform_clip(clip))
    assert loaded.featurizer.n_features_out == 2 * (8 + 3)
    live = FramePath(LiveModel.load(options_saved).frame_model())
    state, index = live.new_state(), np.arange(20, dtype=np.int64)
    codes = [live.code(clip.positions[t], index, state, clip.fps, 0.25) for t in range(clip.n_frames)]
    assert codes == loaded.codebook.predict(features).tolist()


def test_body_block_without_its_arrays_is_refused(options_saved, tmp_path):
    path = _rewrite(options_saved, tmp_path / "no-body.npz", lambda n, v: None if n == "body.components" else v)
    with pytest.raises(BundleError, match="body_components=3 but lacks arrays \\['body.components'\\]"):
        ModelBundle.load(path)


def test_heading_block_and_acceleration_round_trip_and_code_live(bundle, tmp_path):
    clips = MotionGenerator(seed=3).library(n_per_class=3, n_subjects=2)
    featurizer = FrameFeaturizer(clips[0].layout, n_components=8, velocity=True, standardize=True,
                                 heading_components=3, acceleration=True, position_weight=2.0).fit(clips)
    codebook = Codebook(n_words=12).fit(np.concatenate(featurizer.transform(clips)))
    saved = replace(bundle, featurizer=featurizer, codebook=codebook).save(tmp_path / "heading.npz")
    loaded = ModelBundle.load(saved)
    clip = MotionGenerator(seed=9).clip("squat")
    np.testing.assert_array_equal(loaded.featurizer.transform_clip(clip), featurizer.transform_clip(clip))
    assert loaded.featurizer.n_features_out == 3 * (8 + 3)
    # The server's loader (no scikit-learn) and the compiled path code it as the batch path does.
    live = FramePath(LiveModel.load(saved).frame_model())
    state, index = live.new_state(), np.arange(20, dtype=np.int64)
    codes = [live.code(clip.positions[t], index, state, clip.fps, 0.25) for t in range(clip.n_frames)]
    assert codes == loaded.codebook.predict(loaded.featurizer.transform_clip(clip)).tolist()
    path = _rewrite(saved, tmp_path / "no-heading.npz", lambda n, v: None if n == "heading.mean" else v)
    with pytest.raises(BundleError, match="heading_components=3 but lacks arrays \\['heading.mean'\\]"):
        ModelBundle.load(path)


@BOTH_LOADERS
def test_body_block_of_the_wrong_shape_is_refused(options_saved, tmp_path, load):
    path = _rewrite(options_saved, tmp_path / "short-body.npz", lambda n, v: v[:, :2] if n == "body.components" else v)
    with pytest.raises(BundleError, match="body.components has shape \\(60, 2\\), expected \\(60, 3\\)"):
        load(path)


@pytest.mark.parametrize("which", ["bundle", "options"])
def test_live_model_decides_exactly_as_the_bundle(bundle, saved, options_bundle, options_saved, which):
    from tabow.engine.recognizer import Engine
    from tabow.streamer.protocol import FrameMessage

    bundle, saved = (bundle, saved) if which == "bundle" else (options_bundle, options_saved)
    live = LiveModel.load(saved)
    assert live.input_layout == bundle.input_layout and live.n_words == bundle.n_words
    assert live.window_lengths_s == bundle.window_lengths_s and live.null_threshold == bundle.null_threshold
    clip = MotionGenerator(seed=9).clip("squat")
    frames = [FrameMessage("cam/0", s, s / clip.fps, clip.layout, p, clip.fps) for s, p in enumerate(clip.positions)]

    def decisions(model):
        engine = Engine(model)
        return [(d.seq, d.label, d.confidence, d.scores, d.neighbors) for d in map(engine.process, frames) if d]

    from_file = decisions(live)
    assert from_file == decisions(bundle) and len(from_file) > 5


@pytest.mark.parametrize("which", ["bundle", "options"])
def test_the_live_model_loads_without_scikit_learn(saved, options_saved, which):
    saved = saved if which == "bundle" else options_saved
    import subprocess
    import sys

    code = ("import sys; from tabow.engine.live_model import LiveModel; from tabow.engine.server import "
            f"RecognitionServer; RecognitionServer(LiveModel.load({str(saved)!r})); "
            "sys.exit(3 if any(m.split('.')[0] == 'sklearn' for m in sys.modules) else 0)")
    assert subprocess.run([sys.executable, "-c", code], timeout=120).returncode == 0


def _rezip(src, dst, writers):
    """``src`` copied member by member to ``dst``, each member named in ``writers`` written by its function
    (given the member opened for writing) instead; a name ``writers`` lists twice is written twice."""
    with zipfile.ZipFile(src) as source, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as out:
        for info in source.infolist():
            for write in writers.get(info.filename, [None]):
                if write is None:
                    out.writestr(info.filename, source.read(info.filename))
                    continue
                with out.open(info.filename, "w", force_zip64=True) as file:
                    write(file)
    return dst


def _zeros(shape, descr):
    """What writes an .npy member of zeros of ``shape`` and ``descr``, a few MiB at a time."""
    def write(file):
        np.lib.format.write_array_header_1_0(file, {"descr": descr, "fortran_order": False, "shape": shape})
        left = int(np.prod(shape)) * np.dtype(descr).itemsize
        chunk = bytes(2**22)
        while left:
            file.write(chunk[:min(left, len(chunk))])
            left -= min(left, len(chunk))
    return write


@EVERY_CONSUMER
def test_a_header_claiming_more_than_its_member_holds_is_refused_before_any_array_is_read(saved, tmp_path, load):
    # 157 KB whose header states 768 TB: numpy's allocation failed with a traceback naming no file.
    def header_only(file):
        np.lib.format.write_array_header_1_0(file, {"descr": "<f8", "fortran_order": False, "shape": (10**12, 36)})

    path = _rezip(saved, tmp_path / "claim.npz", {"library.vectors.npy": [header_only]})
    with pytest.raises(BundleError, match=f"^{path}: array library.vectors is truncated or tampered with: its header "
                                          "states shape \\(1000000000000, 36\\) of float64 \\(2.75e\\+08 MiB\\), but "
                                          "its member holds 0 bytes after the header$"):
        load(path)


@pytest.fixture(scope="module")
def bomb(saved, tmp_path_factory):
    """A bundle whose library is zeros over the memory limit, deflated to under a megabyte: consistent shapes,
    so only its size is wrong."""
    rows = MAX_BUNDLE_BYTES // (36 * 8) + 1
    return _rezip(saved, tmp_path_factory.mktemp("bomb") / "bomb.npz",
                  {"library.vectors.npy": [_zeros((rows, 36), "<f8")],
                   "library.clip_ids.npy": [_zeros((rows,), "<U1")], "library.labels.npy": [_zeros((rows,), "<U1")]})


@EVERY_CONSUMER
def test_arrays_over_the_memory_limit_are_refused_naming_the_largest_before_it_is_inflated(bomb, load):
    assert bomb.stat().st_size < 2**20
    tracemalloc.start()
    try:
        with pytest.raises(BundleError, match=f"^{bomb}: model bundle would take 5.. MiB in memory, over the 512 MiB "
                                              "a bundle may take \\(array library.vectors of shape \\(1864136, 36\\): "
                                              "512 MiB\\); refused before reading it$"):
            load(bomb)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 64 * 2**20  # numpy's arrays are traced: the library was never allocated


@BOTH_LOADERS
def test_a_dictionary_whose_atom_matrices_would_pass_the_memory_limit_is_refused(saved, tmp_path, load):
    # 1.5 MB of atoms, whose Gram matrices (in double and single precision) would take 536 MiB.
    atoms = 5300
    with np.load(saved) as data:
        n_classes = len(data["classifier.classes"])
    wide = {"classifier.dictionary": np.zeros((36, atoms)), "classifier.atom_classes": np.zeros(atoms, np.int64),
            "classifier.class_mean_codes": np.zeros((n_classes, atoms))}
    path = _rewrite(saved, tmp_path / "atoms.npz", lambda n, v: wide.get(n, v))
    with pytest.raises(BundleError, match="over the 512 MiB a bundle may take \\(the classifier's atom matrices: "
                                          "536 MiB\\)"):
        load(path)


@pytest.mark.skipif(sys.platform != "linux", reason="an address-space limit as Linux sets it")
def test_a_bundle_within_the_limit_but_beyond_the_memory_left_is_refused_naming_the_file(saved, tmp_path):
    rows = 300 * 2**20 // (36 * 8)
    path = _rezip(saved, tmp_path / "large.npz",
                  {"library.vectors.npy": [_zeros((rows, 36), "<f8")],
                   "library.clip_ids.npy": [_zeros((rows,), "<U1")], "library.labels.npy": [_zeros((rows,), "<U1")]})
    code = ("import resource, sys\n"
            "from tabow.engine.live_model import LiveModel\n"
            "from tabow.models.bundle import BundleError\n"
            "size = int(open('/proc/self/statm').read().split()[0]) * resource.getpagesize()\n"
            "resource.setrlimit(resource.RLIMIT_AS, (size + 150 * 2**20, resource.RLIM_INFINITY))\n"
            f"try:\n    LiveModel.load({str(path)!r})\n"
            "except BundleError as exc:\n    print(exc)\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.stdout.startswith(f"{path}: not enough memory to read the model bundle ("), done.stdout + done.stderr


@EVERY_CONSUMER
def test_a_member_written_twice_is_refused(saved, tmp_path, load):
    # zipfile reads the later of two members of one name: a second, all-zero codebook had been served silently.
    def zero_centers(file):
        with np.load(saved) as data:
            np.lib.format.write_array(file, np.zeros_like(data["codebook.centers"]))

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # zipfile's "Duplicate name"
        path = _rezip(saved, tmp_path / "twice.npz", {"codebook.centers.npy": [None, zero_centers]})
    with pytest.raises(BundleError, match=f"^{path}: the archive holds more than one member named codebook.centers"):
        load(path)


@EVERY_CONSUMER
def test_a_class_named_twice_is_refused(saved, tmp_path, load):
    def same_name(name, value):
        return np.full_like(value, value[0]) if name == "classifier.classes" else value

    path = _rewrite(saved, tmp_path / "classes.npz", same_name)
    with pytest.raises(BundleError, match=f"^{path}: array classifier.classes names '.*' more than once$"):
        load(path)


@EVERY_CONSUMER
@pytest.mark.parametrize("key, value, problem", [
    ("null_threshold", 1.5, "null_threshold is 1.5; expected a finite number from 0 to 1 or null"),
    ("serving", {"null_threshold": 1.5}, "serving setting null_threshold is 1.5; expected a number from 0 to 1"),
    ("serving", {"code_iter": 10**12}, "serving setting code_iter is 1000000000000; expected a whole number from 1 "
                                       "to 10,000"),
    ("code_max_iter", 10**15, "code_max_iter is 1000000000000000; expected a whole number from 1 to 10,000"),
    ("n_fit_frames", "x", "n_fit_frames is 'x'; expected a whole number >= 0"),
    ("extra", "hello", "extra is 'hello'; expected a JSON object"),
    ("extra", [1, 2], "extra is \\[1, 2\\]; expected a JSON object")])
def test_metadata_every_consumer_reads_alike_is_refused_alike(saved, tmp_path, load, key, value, problem):
    with pytest.raises(BundleError, match=f"bad.npz: inconsistent model bundle: {problem}"):
        load(_rewrite(saved, tmp_path / "bad.npz", _with_meta(key, value)))


@EVERY_CONSUMER
@pytest.mark.parametrize("key, value, problem", [
    ("bogus", 1, "featurizer_params has unknown parameters \\['bogus'\\]; this tabow knows \\['layout'"),
    ("velocity", "false", "featurizer_params.velocity is 'false'; expected true or false"),
    ("acceleration", True, "featurizer_params.acceleration is true without velocity"),
    ("n_neighbors", "x", "featurizer_params.n_neighbors is 'x'; expected a whole number >= 1"),
    ("position_weight", -1, "featurizer_params.position_weight is -1; expected a finite number > 0"),
    ("pca_energy", 1.5, "featurizer_params.pca_energy is 1.5; expected a finite number > 0 and <= 1"),
    ("random_state", "seed", "featurizer_params.random_state is 'seed'; expected a whole number >= 0"),
    ("velocity_span_s", 1e9, "featurizer_params.velocity_span_s is 1e\\+09 s, longer than the shortest window "
                             "\\(1 s\\)")])
def test_a_featurizer_parameter_the_featurizer_cannot_take_is_refused_alike(saved, tmp_path, load, key, value,
                                                                            problem):
    def change(name, array):
        if name != "metadata":
            return array
        meta = json.loads(str(array))
        meta["featurizer_params"][key] = value
        if key == "acceleration":
            meta["featurizer_params"]["velocity"] = False
        return np.str_(json.dumps(meta))

    with pytest.raises(BundleError, match=f"bad.npz: inconsistent model bundle: {problem}"):
        load(_rewrite(saved, tmp_path / "bad.npz", change))


@EVERY_CONSUMER
def test_an_lpp_mean_of_the_wrong_length_is_refused_alike(saved, tmp_path, load):
    path = _rewrite(saved, tmp_path / "mean.npz", lambda n, v: v[:1] if n == "lpp.mean" else v)
    with pytest.raises(BundleError, match=f"^{path}: array lpp.mean has shape \\(1,\\), expected \\(190,\\): one "
                                          "per pairwise distance of kinect-v1$"):
        load(path)


def test_the_featurizer_parameters_the_file_knows_are_the_featurizers():
    assert sorted(FEATURIZER_PARAMS) == sorted(FrameFeaturizer().get_params())
