"""Fixtures of the data tests."""

from __future__ import annotations

import cv2
import pytest

from sbmvtrack.data.photo import sources


@pytest.fixture
def opened_image_files(monkeypatch) -> list[str]:
    """The path of every image that cv2.imread opens during the test, in order (the photo cache emptied
    before, so that each photo is read again, and after, so that later tests read through the real decoder)."""
    opened: list[str] = []
    real_imread = cv2.imread

    def recording_imread(path, *args):
        opened.append(str(path))
        return real_imread(path, *args)

    sources.load_photo.cache_clear()
    monkeypatch.setattr(cv2, "imread", recording_imread)
    yield opened
    sources.load_photo.cache_clear()
