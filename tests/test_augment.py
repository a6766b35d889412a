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


def _offsets_of(cropped: torch.Tensor, image: torch.Tensor, pad: int) -> list[tuple[int, int]]:
    """Recover each crop's offset from where the image's centre pixel (unique value, never an edge) landed."""
    size = image.shape[-1]
    centre = image[0, 0, size // 2, size // 2]
    found = []
    for out in cropped:
        rows, cols = torch.nonzero(out[0] == centre, as_tuple=True)
        assert len(rows) == 1  # unique: the offset is identifiable
        found.append((size // 2 - rows.item() + pad, size // 2 - cols.item() + pad))
    return found


def test_crop_offsets_are_uniform_over_all_offsets_and_the_centre_offset_is_the_identity():
    from scipy.stats import chisquare

    pad, size, n = 3, 16, 49 * 60  # 49 offsets, 60 expected per offset
    image = torch.arange(float(size * size)).reshape(1, 1, size, size)  # every pixel distinct
    cropped = random_crop(image.repeat(n, 1, 1, 1), pad, torch.Generator().manual_seed(11))
    offsets = _offsets_of(cropped, image, pad)
    counts = torch.zeros(2 * pad + 1, 2 * pad + 1)
    for dy, dx in offsets:
        assert 0 <= dy <= 2 * pad and 0 <= dx <= 2 * pad
        counts[dy, dx] += 1
    assert (counts > 0).all()  # every one of the (2p+1)^2 offsets occurs
    assert chisquare(counts.flatten().numpy()).pvalue > 1e-3
    centred = [i for i, o in enumerate(offsets) if o == (pad, pad)]
    assert centred and all(torch.equal(cropped[i], image[0]) for i in centred)
    shifted = [i for i, o in enumerate(offsets) if o != (pad, pad)]
    assert all(not torch.equal(cropped[i], image[0]) for i in shifted)


def test_crop_shifts_content_by_the_offset_with_replicated_edges():
    pad, size = 2, 6
    image = torch.arange(float(size * size)).reshape(1, 1, size, size)
    cropped = random_crop(image.repeat(200, 1, 1, 1), pad, torch.Generator().manual_seed(0))
    offsets = _offsets_of(cropped, image, pad)
    for out, (dy, dx) in zip(cropped, offsets, strict=True):
        rows = (torch.arange(size) + dy - pad).clamp(0, size - 1)  # replicate padding = clamped indices
        cols = (torch.arange(size) + dx - pad).clamp(0, size - 1)
        assert torch.equal(out[0], image[0, 0][rows][:, cols])


def test_a_one_pixel_pad_still_crops():
    image = torch.arange(36.0).reshape(1, 1, 6, 6).repeat(64, 1, 1, 1)
    out = random_crop(image, pad=1, generator=torch.Generator().manual_seed(0))
    assert len({tuple(o.flatten().tolist()) for o in out}) == 9  # all 3 x 3 offsets occur
