"""The keyframe ray store (Co-SLAM style; docs/protocol.md, "keyframe ray store").

Each keyframe keeps a fixed fraction of its pixels, chosen uniformly without replacement over the whole
image and without depth filtering: camera-frame direction, colour and depth. Bundle adjustment draws its
rays uniformly from all stored rays and transforms each with its own keyframe's current pose. Storing
rays rather than images is what makes a global keyframe set affordable.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class RayBatch:
    directions: torch.Tensor  # [R, 3] camera-frame (OpenGL, |z| = 1)
    rgb: torch.Tensor  # [R, 3]
    depth: torch.Tensor  # [R] metres, 0 = no measurement
    keyframe: torch.Tensor  # [R] long: position of the ray's keyframe in the store


class KeyframeStore:
    """Rays of every keyframe so far; `sample` never asks for more rays than the store holds."""

    def __init__(self, rays_per_keyframe: int, device: torch.device) -> None:
        if rays_per_keyframe < 1:
            raise ValueError("a keyframe must store at least one ray (raise mapping.keyframe_fraction)")
        self.rays_per_keyframe = rays_per_keyframe
        self.device = device
        self.frame_ids: list[int] = []
        self._rays: list[torch.Tensor] = []  # one [n, 7] tensor per keyframe: direction, rgb, depth
        self._all: torch.Tensor | None = None  # concatenation cache, rebuilt after an insert
        self._owner: torch.Tensor | None = None  # [total] keyframe position of every cached ray

    @classmethod
    def for_image(cls, height: int, width: int, fraction: float, device: torch.device) -> KeyframeStore:
        """The store of a run on height x width images: `fraction` of each keyframe's pixels, at least one."""
        return cls(max(1, int(height * width * fraction)), device)

    def __len__(self) -> int:
        return len(self.frame_ids)

    @property
    def total_rays(self) -> int:
        return sum(len(r) for r in self._rays)

    def add(
        self,
        frame_id: int,
        directions: torch.Tensor,
        rgb: torch.Tensor,
        depth: torch.Tensor,
        generator: torch.Generator,
    ) -> None:
        """Store a random subset of one frame's pixels (directions [H, W, 3], rgb [H, W, 3], depth [H, W])."""
        flat = torch.cat([directions.reshape(-1, 3), rgb.reshape(-1, 3), depth.reshape(-1, 1)], -1)
        keep = min(self.rays_per_keyframe, len(flat))
        chosen = sample_without_replacement(len(flat), keep, generator)
        self._rays.append(flat[chosen.to(flat.device)].to(self.device))
        self.frame_ids.append(frame_id)
        self._all = None

    def sample(self, count: int, generator: torch.Generator) -> RayBatch:
        """Up to `count` rays drawn uniformly without replacement from all stored rays."""
        if not self._rays:
            raise RuntimeError("the keyframe store is empty: add a keyframe before sampling")
        if self._all is None:
            self._all = torch.cat(self._rays)
            self._owner = torch.cat(
                [torch.full((len(r),), k, dtype=torch.long, device=self.device) for k, r in enumerate(self._rays)]
            )
        assert self._owner is not None  # built together with self._all
        count = min(count, len(self._all))
        chosen = sample_without_replacement(len(self._all), count, generator).to(self.device)
        rays = self._all[chosen]
        return RayBatch(rays[:, 0:3], rays[:, 3:6], rays[:, 6], self._owner[chosen])


def sample_without_replacement(population: int, count: int, generator: torch.Generator) -> torch.Tensor:
    """`count` distinct indices in [0, population), uniformly at random (CPU generator, CPU tensor).

    A full permutation costs O(population); for a small draw from a large store (late in a long
    sequence the store holds millions of rays) random draws with duplicate rejection are far cheaper.
    """
    if count > population:
        raise ValueError(f"cannot draw {count} distinct items from {population}")
    if 4 * count >= population:
        return torch.randperm(population, generator=generator)[:count]
    chosen = torch.empty(0, dtype=torch.long)
    while len(chosen) < count:
        draw = torch.randint(population, (2 * (count - len(chosen)),), generator=generator)
        merged = torch.cat([chosen, draw])
        unique, first = _first_occurrences(merged)
        chosen = unique[torch.argsort(first)][:count]
    return chosen


def _first_occurrences(values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Distinct values and the position of the first occurrence of each (keeps the draw order random)."""
    unique, inverse = torch.unique(values, return_inverse=True)
    positions = torch.arange(len(values))
    first = torch.full((len(unique),), len(values), dtype=torch.long).scatter_reduce(0, inverse, positions, "amin")
    return unique, first


@dataclass
class MappedFrame:
    """A frame kept for optimisation: its images, pose, valid pixels and the voxels it saw."""

    index: int
    rgb: torch.Tensor  # [H, W, 3]
    depth: torch.Tensor  # [H, W] metres, 0 where invalid
    c2w: torch.Tensor  # [4, 4]
    pixels: torch.Tensor  # [P] flat indices of the pixels with valid depth
    voxels: torch.Tensor  # [K] sorted ids (CPU) of the voxels its depth allocated or touched


class CoverageKeyframes:
    """Keyframes and their selection by voxel coverage (H2-Mapping's, as in the reference implementation).

    Selection is greedy max coverage: the keyframe seeing the most voxels not optimised recently goes
    first; its voxels are then marked covered. When all are covered, everything but the last pick's
    voxels becomes uncovered again. The coverage state persists across frames.
    """

    def __init__(self, window: int, insert_ratio: float, max_gap: int) -> None:
        self.window = window
        self.insert_ratio = insert_ratio
        self.max_gap = max_gap
        self.frames: list[MappedFrame] = []
        self.uncovered = torch.zeros(0, dtype=torch.bool)
        self.last_pick = 0

    def __len__(self) -> int:
        return len(self.frames)

    def add(self, frame: MappedFrame) -> None:
        self.frames.append(frame)
        self._grow(int(frame.voxels.max()) + 1 if len(frame.voxels) else 0)
        self.uncovered[frame.voxels] = True

    def _grow(self, size: int) -> None:
        if size > len(self.uncovered):
            self.uncovered = torch.cat([self.uncovered, torch.zeros(size - len(self.uncovered), dtype=torch.bool)])

    def overlap_with_last(self, voxels: torch.Tensor) -> float:
        """|V ∩ V_last| / |V ∪ V_last| of sorted voxel id sets."""
        last = self.frames[-1].voxels
        both = torch.cat([voxels, last])
        union = len(torch.unique(both))
        return (len(voxels) + len(last) - union) / max(union, 1)

    def should_insert(self, frame: MappedFrame) -> bool:
        """A frame becomes a keyframe when it sees new enough space or the last keyframe is too old."""
        too_old = frame.index - self.frames[-1].index > self.max_gap
        return too_old or self.overlap_with_last(frame.voxels) < self.insert_ratio

    def select(self) -> list[MappedFrame]:
        """All keyframes while they fit the window, else `window` of them by greedy max coverage."""
        if len(self.frames) <= self.window:
            return list(self.frames)
        chosen: list[int] = []
        for _ in range(self.window):
            scores = self._scores(chosen)
            if max(scores) <= 0:
                for frame in self.frames:
                    self.uncovered[frame.voxels] = True
                self.uncovered[self.frames[self.last_pick].voxels] = False
                scores = self._scores(chosen)
            self.last_pick = max(range(len(scores)), key=scores.__getitem__)
            chosen.append(self.last_pick)
            self.uncovered[self.frames[self.last_pick].voxels] = False
        return [self.frames[i] for i in chosen]

    def _scores(self, chosen: list[int]) -> list[int]:
        return [-1 if i in chosen else int(self.uncovered[frame.voxels].sum()) for i, frame in enumerate(self.frames)]
