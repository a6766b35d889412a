"""D5 random crop: replicate padding, a per-sample offset shared by observation and goal, one coin per batch."""

import torch

from crl.augment import maybe_random_crop, random_crop


def test_crop_keeps_shape_and_replicates_edges():
    # a 1x1x4x4 ramp; with pad 4 every crop is a shifted ramp whose out-of-image pixels repeat the edge values
    image = torch.arange(16.0).reshape(1, 1, 4, 4)
    seen = set()
    g = torch.Generator().manual_seed(0)
    for _ in range(200):
        out = random_crop(image, pad=4, generator=g)
        assert out.shape == image.shape
        # replicate padding never invents values: every output pixel is a pixel of the input
        assert set(out.flatten().tolist()) <= set(image.flatten().tolist())
        seen.add(tuple(out.flatten().tolist()))
    assert len(seen) > 40  # 81 possible offsets, many drawn
    corner = torch.full((1, 1, 4, 4), 0.0)
    corner[..., 0, 0] = 15.0  # top-left edge pixel dominates a crop shifted fully up-left
    fully_shifted = [random_crop(corner, 4, torch.Generator().manual_seed(s)) for s in range(300)]
    assert any(torch.all(o == 15.0) for o in fully_shifted)


def test_zero_offset_is_identity_and_pad_zero_is_noop():
    image = torch.rand(3, 2, 5, 5)
    assert torch.equal(random_crop(image, pad=0), image)


def test_observation_and_goal_share_each_samples_offset():
    b = 16
    base = torch.rand(b, 3, 12, 12)
    g = torch.Generator().manual_seed(1)
    obs, goal = maybe_random_crop(base, base.clone(), prob=1.0, pad=4, generator=g)
    assert torch.equal(obs, goal)  # identical inputs stay identical only if offsets are shared
    assert not torch.equal(obs, base)


def test_offsets_differ_between_samples():
    image = torch.arange(144.0).reshape(1, 1, 12, 12).repeat(64, 1, 1, 1)
    out = random_crop(image, pad=4, generator=torch.Generator().manual_seed(2))
    assert len({tuple(o.flatten().tolist()) for o in out}) > 20


def test_one_coin_per_batch_with_probability():
    base = torch.rand(8, 3, 12, 12)
    g = torch.Generator().manual_seed(3)
    cropped = 0
    trials = 2000
    for _ in range(trials):
        obs, _ = maybe_random_crop(base, base, prob=0.5, pad=4, generator=g)
        changed = [not torch.equal(obs[i], base[i]) for i in range(8)]
        if any(changed):
            cropped += 1
        else:
            assert obs is base  # the whole batch is left alone when the coin says no
    assert abs(cropped / trials - 0.5) < 0.05
    assert maybe_random_crop(base, base, prob=0.0, pad=4, generator=g)[0] is base
