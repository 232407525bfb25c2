import torch

from engine.slam.keyframes import KeyframeStore, sample_without_replacement


def frame_tensors(value: float, h: int = 48, w: int = 64):
    # every pixel carries a unique id in its depth so a stored ray can be traced back to its pixel
    directions = torch.randn(h, w, 3)
    rgb = torch.full((h, w, 3), value)
    depth = torch.arange(h * w, dtype=torch.float32).reshape(h, w) + 1
    return directions, rgb, depth


def test_store_keeps_its_fraction_and_never_returns_more_than_it_holds():
    gen = torch.Generator().manual_seed(1)
    rays = int(64 * 48 * 0.05)  # 153 rays per keyframe: fewer than a 2048-ray mapping batch
    store = KeyframeStore(rays, torch.device("cpu"))
    store.add(0, *frame_tensors(0.0), generator=gen)
    batch = store.sample(2048, gen)
    assert len(batch.depth) == 153 and len(torch.unique(batch.depth)) == 153
    store.add(5, *frame_tensors(0.5), generator=gen)
    store.add(10, *frame_tensors(1.0), generator=gen)
    assert store.frame_ids == [0, 5, 10] and store.total_rays == 459
    batch = store.sample(2048, gen)
    assert len(batch.keyframe) == 459
    # each ray is tagged with the keyframe it came from; 153 rays of each
    assert torch.equal(batch.rgb[:, 0], batch.keyframe.float() * 0.5)
    assert torch.equal(torch.bincount(batch.keyframe), torch.tensor([153, 153, 153]))
    small = store.sample(100, gen)
    assert len(small.depth) == 100


def test_sampling_without_replacement_is_distinct_in_both_regimes():
    gen = torch.Generator().manual_seed(2)
    for population, count in [(10, 10), (1000, 400), (1_000_000, 2048)]:
        drawn = sample_without_replacement(population, count, gen)
        assert len(drawn) == count and len(torch.unique(drawn)) == count
        assert drawn.min() >= 0 and drawn.max() < population
    # the rejection branch is uniform: every index of a small population is hit about equally often
    counts = torch.zeros(100)
    for _ in range(2000):
        counts[sample_without_replacement(100, 20, gen)] += 1
    assert counts.min() > 300 and counts.max() < 500  # expectation 400


def test_the_keyframe_variant_samples_every_pixel_of_every_keyframe():
    """The strategy study's keyframe variant (mapping.keyframe_fraction 1): the store holds whole keyframes,
    so bundle adjustment draws from every pixel of the whole keyframe set, not a 5 % subset of each."""
    gen = torch.Generator().manual_seed(3)
    store = KeyframeStore.for_image(6, 8, 1.0, torch.device("cpu"))
    subset = KeyframeStore.for_image(6, 8, 0.05, torch.device("cpu"))
    for k in range(3):
        store.add(k, *frame_tensors(0.5 * k, 6, 8), generator=gen)
        subset.add(k, *frame_tensors(0.5 * k, 6, 8), generator=gen)
    assert store.total_rays == 3 * 48 and subset.total_rays == 3 * 2
    batch = store.sample(10_000, gen)
    # each keyframe's 48 pixel ids 1..48, once each
    for k in range(3):
        ids = batch.depth[batch.keyframe == k].sort().values
        assert torch.equal(ids, torch.arange(1, 49, dtype=torch.float32))
