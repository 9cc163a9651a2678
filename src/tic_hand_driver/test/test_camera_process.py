"""camera_process.RenderProcess: the child renders what CameraModel renders in-process (plain tier)."""

import numpy as np
import pytest

from tic_hand_driver.camera_model import CameraModel, CameraParams
from tic_hand_driver.camera_process import CAMERA_RNG_STREAM, RenderError, RenderProcess


def test_frames_equal_the_in_process_render_in_order_and_errors_are_reported():
    params = CameraParams()
    renderer = RenderProcess(params, seed=7)
    try:
        reference = CameraModel(params)
        rng = np.random.default_rng([7, CAMERA_RNG_STREAM])
        for yaw, height in [(0.0, 0.0), (0.6, -0.002), (1.2, 0.001)]:
            expected = reference.render(yaw, height, rng)
            data = renderer.render(yaw, height)
            assert len(data) == params.height * params.width * 3
            np.testing.assert_array_equal(np.frombuffer(data, np.uint8).reshape(expected.shape), expected)
        with pytest.raises(RenderError, match="finite"):
            renderer.render(float("nan"), 0.0)       # the child's ValueError comes back as a RenderError
        assert len(renderer.render(0.1, 0.0)) == params.height * params.width * 3   # and it goes on
    finally:
        renderer.close()
    assert not renderer._process.is_alive()
    with pytest.raises(RenderError, match="gone"):
        renderer.render(0.0, 0.0)
