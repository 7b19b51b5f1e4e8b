"""The per-page rules of :mod:`app.web.declutter` as functions: which handles are at a
camera, which labels would cover others (the browser tests check what pages show:
``tests/web/test_web_handles.py``, ``tests/web/test_web_clutter.py``)."""

from __future__ import annotations

import numpy as np

from app.scenario.viewing import CameraView
from app.web.declutter import NEAR_CAMERA_M, Label, covered_labels, near_handles

VIEW = CameraView(np.array([0.0, -0.3, 0.0]), np.zeros(3), np.array([0.0, 0.0, 1.0]), 0.8)


def test_only_shown_handles_at_the_camera_are_hidden() -> None:
    cam = VIEW.position_m
    handles = [("/a", cam + [0.0, 0.01, 0.0], True),            # on the lens
               ("/b", cam + [0.0, NEAR_CAMERA_M * 1.5, 0.0], True),
               ("/c", cam, False)]                               # hidden by the scene
    assert near_handles(handles, cam) == {"/a"}


def _label(name: str, x: float, z: float, priority: int, text: str = "left target") -> Label:
    return Label(name, np.array([x, 0.0, z]), text, "top-center", priority, True)


def test_a_label_over_one_placed_first_is_hidden_and_apart_ones_are_kept() -> None:
    labels = [_label("/obstacle/label", 0.001, 0.0, 2), _label("/target/label", 0.0, 0.0, 0),
              _label("/far/label", 0.1, 0.05, 1)]
    assert covered_labels(labels, VIEW, 1280, 800) == {"/obstacle/label"}


def test_labels_under_a_hidden_node_and_behind_the_camera_are_not_placed() -> None:
    labels = [_label("/frustum/label", 0.0, 0.0, 0), _label("/target/label", 0.0, 0.0, 1),
              Label("/behind/label", np.array([0.0, -0.6, 0.0]), "x", "top-center", 0, True)]
    assert covered_labels(labels, VIEW, 1280, 800, hidden={"/frustum"}) == set()
