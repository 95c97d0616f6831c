"""The camera's whole path without a camera: a model trained on Kinect-layout clips re-expressed in COCO-17
(`tabow train --layout coco-17`) recognises a pose network's people, carried as real depthai messages through
``DepthAISource``, ZeroMQ and the recognition server."""

from __future__ import annotations

import datetime
import threading

import numpy as np
import pytest
import zmq

dai = pytest.importorskip("depthai")

from tabow.engine.server import RecognitionServer  # noqa: E402
from tabow.models.bundle import ModelBundle  # noqa: E402
from tabow.streamer.clip import save_clip  # noqa: E402
from tabow.streamer.depthai_source import DepthAISource  # noqa: E402
from tabow.streamer.generated import MotionGenerator  # noqa: E402
from tabow.streamer.publishers import FramePublisher  # noqa: E402
from tabow.tools.cli import main  # noqa: E402
from test_server import read_until, subscriber  # noqa: E402

# Where a camera sees a face, from its head: the nose in front, eyes and ears to the sides (metres, Kinect axes).
FACE = np.asarray([[0, -0.02, -0.08], [0.03, 0.01, -0.07], [-0.03, 0.01, -0.07], [0.07, 0, -0.02],
                   [-0.07, 0, -0.02]], np.float32)


def _camera_messages(positions: np.ndarray, fps: float) -> list:
    """What a pose network sends for one person at ``positions`` (T, 17, 3) COCO-17 metres in Kinect camera
    space, 2.5 m in front of the camera: one ``SpatialImgDetections`` per frame, millimetres in DepthAI's axes."""
    messages = []
    for seq, joints in enumerate(positions):
        mm = joints * np.float32(1000) * np.asarray([-1, 1, 1], np.float32) + [0, 0, 2500]
        detection = dai.SpatialImgDetection()
        detection.confidence = 0.9
        detection.setKeypoints([dai.SpatialKeypoint(0.5, 0.5, 0.0, float(x), float(y), float(z), 0.9, 0, "")
                                for x, y, z in mm])
        message = dai.SpatialImgDetections()
        message.detections = [detection]
        message.setSequenceNum(seq)
        message.setTimestamp(datetime.timedelta(seconds=seq / fps))
        messages.append(message)
    return messages


class _Network(dai.node.ThreadedHostNode):
    """A host node standing in for the pose network: it sends prepared detections."""

    def __init__(self) -> None:
        super().__init__()
        self.out = self.createOutput()
        self.messages: list = []

    def run(self) -> None:
        for message in self.messages:
            if not self.isRunning():
                return
            self.out.send(message)


def test_a_model_trained_in_coco_17_recognises_the_cameras_people_through_the_server(tmp_path):
    folder = tmp_path / "library"
    folder.mkdir()
    for k, clip in enumerate(MotionGenerator(seed=0).library(n_per_class=5, n_subjects=3)):
        save_clip(folder / f"{k}.npz", clip)  # kinect-v1, as the datasets are
    model = tmp_path / "coco.npz"
    assert main(["train", "clips", "--data", str(folder), "--layout", "coco-17", "--words", "32", "--windows", "1",
                 "2", "--out", str(model)]) == 0
    bundle = ModelBundle.load(model)
    assert bundle.input_layout == "coco-17"

    performer = MotionGenerator(seed=1).stream(n_segments=4)  # a performer the library never saw
    seen = performer.in_layout("coco-17").positions + np.pad(FACE, ((0, 12), (0, 0)))[None]
    truth = performer.frame_labels
    server = RecognitionServer(bundle, "tcp://127.0.0.1:*", "tcp://127.0.0.1:*")
    with zmq.Context() as context, server.serve_in_thread(), dai.Pipeline(False) as pipeline:
        results = subscriber(context, server.results_address)
        network = pipeline.create(_Network)
        network.messages = _camera_messages(seen, performer.fps)
        source = DepthAISource(camera="oak", timeout_s=0.5).attach(pipeline, network.out)
        pipeline.start()
        try:
            with source, FramePublisher(server.frames_address, linger_ms=0) as publisher:
                assert publisher.wait_for_subscribers(1, 5.0)
                sender = threading.Thread(target=publisher.replay, args=(source,), kwargs={"speed": 4.0})
                sender.start()
                # Until the server has ended the stream (the source's end-of-stream, once the network falls silent).
                messages = read_until(results, lambda got: any(t == "health" and p["counters"]["ends"] for t, p in got),
                                      60.0)
                sender.join(30.0)
        finally:
            pipeline.stop()
            pipeline.wait()
    decisions = [p for t, p in messages if t == "result.oak/0" and p.get("event") != "end"]
    acted = [(truth[min(p["seq"], len(truth) - 1)], p["label"]) for p in decisions]
    acted = [(t, label) for t, label in acted if t]
    assert len(acted) > 50
    assert sum(t == label for t, label in acted) / len(acted) > 0.7
    assert server.health()["invalid"] == 0
