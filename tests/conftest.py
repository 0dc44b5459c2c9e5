import os
import random

import numpy as np
import pytest
import torch

from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.models import build_model
from sbmvtrack.models.checkpoint import save_inference_model
from tests.dispatch import LOWER_DISPATCH_ENV
from tests.lowisa import LOWISA_FLAG


def _lowisa() -> bool:
    return os.environ.get(LOWISA_FLAG) == "1"


def pytest_configure(config):
    if not _lowisa():
        return
    import cv2

    # OpenCV's universal intrinsics follow OPENCV_CPU_DISABLE; its hand-optimized paths need this switch.
    cv2.setUseOptimized(False)
    # A run that claims the lower level but got the host's kernels would prove nothing.
    want = LOWER_DISPATCH_ENV["ATEN_CPU_CAPABILITY"].upper()
    if torch.backends.cpu.get_cpu_capability() != want:
        raise pytest.UsageError(f"{LOWISA_FLAG}=1 but torch dispatches {torch.backends.cpu.get_cpu_capability()}, "
                                f"not {want}: start it with `python -m tests.lowisa`")


def pytest_report_header(config):
    if _lowisa():
        return [f"lower dispatch level (tests/dispatch.py): torch {torch.backends.cpu.get_cpu_capability()}, "
                f"oneDNN <= {LOWER_DISPATCH_ENV['ONEDNN_MAX_CPU_ISA']}, OpenCV optimized paths off, no IPP"]
    return None


@pytest.fixture(autouse=True)
def _single_thread_and_seeded():
    # The suite runs on 2 cores, often beside other work: one intra-op thread keeps timings sane.
    torch.set_num_threads(1)
    # Every test starts from the same global random state, whichever tests ran before it on its
    # worker (`make test` runs two workers, and which files share one varies from run to run).
    random.seed(0)
    np.random.seed(0)
    torch.manual_seed(0)
    yield


@pytest.fixture
def tiny_cfg():
    return load_config("configs/sbmvtrack_tiny.yaml")


def _calibrated_tiny_model(cfg):
    """Seeded random tiny network whose BatchNorm statistics are fitted to random inputs.

    Plain random init leaves most neurons silent, so the output barely depends on the frame; fitted
    statistics give rates near 0.1 and input-dependent boxes, which the tests below rely on.
    """
    torch.manual_seed(0)
    model = build_model(cfg.model).train()
    gen = torch.Generator().manual_seed(0)
    t, s = cfg.model.template_size, cfg.model.search_size
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
                m.momentum = None  # cumulative mean over the calibration batches
        for _ in range(4):
            z = torch.randn(4, 3, t, t, generator=gen)
            model(z, z, torch.randn(4, 3, s, s, generator=gen))
    return model.eval()


@pytest.fixture(scope="session")
def calibrated_tiny_model():
    """Factory: cfg -> a seeded tiny network with BN statistics fitted to random inputs."""
    return _calibrated_tiny_model


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory, calibrated_tiny_model):
    """(tiny config, its calibrated network, that network's inference checkpoint), one per test module."""
    cfg = load_config("configs/sbmvtrack_tiny.yaml")
    model = calibrated_tiny_model(cfg)
    return cfg, model, save_inference_model(tmp_path_factory.mktemp("tiny") / "tiny.pt", model, cfg)
