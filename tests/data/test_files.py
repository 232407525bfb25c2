"""engine.data.files: the frame order of file listings."""

from pathlib import Path

from engine.data.files import natural_key


def test_natural_sort():
    names = [Path(f"img{i}.png") for i in (10, 2, 1, 0, 11)]
    assert [p.name for p in sorted(names, key=natural_key)] == [
        "img0.png",
        "img1.png",
        "img2.png",
        "img10.png",
        "img11.png",
    ]
