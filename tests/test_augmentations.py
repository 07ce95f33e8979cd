"""Properties of the observation transformations in augmentations.py."""

import pytest
import torch

import augmentations
import ppo_continuous_bae
import ppo_procgen_bae


def gen(seed=0):
    return torch.Generator().manual_seed(seed)


def images(batch=16, seed=0):
    return torch.randint(0, 256, (batch, 64, 64, 3), generator=gen(seed), dtype=torch.uint8)


# Vector augmentations


def test_amplitude_scale_per_element_within_range():
    obs = torch.ones(512, 10)
    out = augmentations.amplitude_scale(obs, gen(), low=0.8, high=1.4)
    assert out.shape == obs.shape and out.dtype == obs.dtype
    assert out.min() >= 0.8 and out.max() <= 1.4
    assert out[0].unique().numel() == 10  # every element draws its own factor
    assert out.min() < 0.85 and out.max() > 1.35


def test_amplitude_scale_per_sample_scales_whole_rows():
    obs = torch.randn(64, 7, generator=gen(1))
    out = augmentations.amplitude_scale(obs, gen(), low=0.6, high=1.2, per_sample=True)
    factors = out / obs
    torch.testing.assert_close(factors, factors[:, :1].expand_as(factors))
    assert factors[:, 0].unique().numel() == 64


def test_gaussian_noise_std():
    obs = torch.zeros(20000, 4)
    out = augmentations.gaussian_noise(obs, gen(), std=0.3)
    assert abs(out.std().item() - 0.3) < 0.01 and abs(out.mean().item()) < 0.01


@pytest.mark.parametrize("name", augmentations.AUGMENTATIONS)
def test_same_seed_same_output_other_seed_differs(name):
    kind = augmentations.AUGMENTATIONS[name][0]
    x = images() if kind == "image" else torch.randn(32, 9, generator=gen(2))
    fn = augmentations.make(name, kind)
    assert torch.equal(fn(x, gen(5)), fn(x, gen(5)))
    assert not torch.equal(fn(x, gen(5)), fn(x, gen(6)))


# Image augmentations


@pytest.mark.parametrize("name", augmentations.names("image"))
def test_image_augmentations_keep_shape_dtype_and_device(name):
    x = images()
    out = augmentations.make(name, "image")(x, gen())
    assert out.shape == x.shape and out.dtype == torch.uint8 and out.device == x.device


@pytest.mark.parametrize(
    "name,at_least",
    [
        ("cutout_color", 20),
        ("random_crop", 20),
        ("cutout", 20),
        ("color_jitter", 20),
        ("random_conv", 20),
        ("rotate", 4),
    ],
)
def test_images_in_a_batch_get_different_parameters(name, at_least):
    # The same image repeated: differing outputs can only come from per-image parameters.
    x = images(1).expand(32, -1, -1, -1).contiguous()
    out = augmentations.make(name, "image")(x, gen(3))
    distinct = {bytes(img.numpy().tobytes()) for img in out}
    assert len(distinct) >= at_least


def test_cutout_color_changes_exactly_one_rectangle_filled_with_one_colour():
    x = torch.zeros(200, 64, 64, 3, dtype=torch.uint8)  # black, so any colour but (0,0,0) shows
    x[..., 0] = 255
    out = augmentations.cutout_color(x, gen(4))
    sizes = set()
    for before, after in zip(x, out):
        changed = (before != after).any(-1)
        rows, cols = changed.any(1).nonzero().flatten(), changed.any(0).nonzero().flatten()
        if rows.numel() == 0:  # the random colour equalled the image colour
            continue
        top, bottom, left, right = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
        box = after[top:bottom, left:right]
        assert changed[top:bottom, left:right].all()
        assert changed.sum() == (bottom - top) * (right - left)  # nothing outside the box
        assert (box == box[0, 0]).all()  # one colour
        h = bottom - top
        assert 7 <= h <= 21 and top == 12 + h  # RAD's Procgen pivot
        w = right - left
        assert left == 24 + min(w, 20) or right == 64
        sizes.add((int(h), int(w)))
    assert len(sizes) > 20


def test_random_crop_is_a_shift_of_the_image():
    x = images(8)
    out = augmentations.random_crop(x, gen(1), pad=4)
    for before, after in zip(x, out):
        found = any(
            torch.equal(
                after[max(0, -dy) : 64 - max(0, dy), max(0, -dx) : 64 - max(0, dx)],
                before[max(0, dy) : 64 + min(0, dy), max(0, dx) : 64 + min(0, dx)],
            )
            for dy in range(-4, 5)
            for dx in range(-4, 5)
        )
        assert found


def test_flip_and_rotate_permute_pixels():
    x = images(32)
    for fn in (augmentations.flip, augmentations.rotate):
        out = fn(x, gen(2))
        # Same pixels per image (a permutation), and some images actually moved.
        assert torch.equal(out.reshape(32, -1, 3).sort(1).values, x.reshape(32, -1, 3).sort(1).values)
        assert 0 < sum(not torch.equal(a, b) for a, b in zip(out, x)) < 32


def test_grayscale_images_have_equal_channels():
    out = augmentations.grayscale(images(64), gen(), p=1.0)
    assert (out[..., 0] == out[..., 1]).all() and (out[..., 1] == out[..., 2]).all()


def test_registry_refuses_wrong_kind_and_unknown_names():
    with pytest.raises(ValueError, match="is for image observations"):
        augmentations.make("cutout_color", "vector")
    with pytest.raises(ValueError, match="is for vector observations"):
        augmentations.make("amplitude_scale", "image")
    with pytest.raises(ValueError, match="unknown augmentation 'nope'"):
        augmentations.make("nope", "image")


def test_make_binds_the_parameters_and_refuses_one_the_augmentation_does_not_take():
    fn = augmentations.make("amplitude_scale", "vector", low=2.0, high=2.0)
    torch.testing.assert_close(fn(torch.ones(3, 2), gen()), torch.full((3, 2), 2.0))
    assert augmentations.parameters("amplitude_scale") == ("low", "high", "per_sample")
    assert augmentations.parameters("gaussian_noise") == ("std",)
    with pytest.raises(ValueError, match=r"'amplitude_scale' takes no std \(it takes: low, high, per_sample\)"):
        augmentations.make("amplitude_scale", "vector", low=2.0, std=5.0)


def test_by_parameter_lists_every_parameter_of_a_kind_with_each_augmentations_default():
    assert augmentations.by_parameter("vector") == {
        "low": {"amplitude_scale": 0.6},
        "high": {"amplitude_scale": 1.2},
        "per_sample": {"amplitude_scale": False},
        "std": {"gaussian_noise": 0.1},
    }
    assert augmentations.by_parameter("image")["p"] == {"grayscale": 0.3, "flip": 0.5}


def test_the_scripts_aug_flags_say_each_default_the_methods_own_and_take_the_interval():
    continuous = {a.dest: a for a in ppo_continuous_bae.build_parser()._actions}
    assert continuous["aug_low"].help == "--aug's low (default: 0.6 for amplitude_scale; bae: 0.8)"
    assert continuous["aug_std"].type.interval == "[0, 1000]" and continuous["aug_std"].default is None
    procgen = {a.dest: a for a in ppo_procgen_bae.build_parser()._actions}
    assert procgen["aug_p"].help == "--aug's p (default: 0.3 for grayscale, 0.5 for flip)"
    assert procgen["aug_p"].type.interval == "[0, 1]" and procgen["aug_kernel_size"].type.interval == "[1, 64]"


def test_resolve_fills_in_the_given_then_the_methods_then_the_augmentations_defaults():
    unset = dict.fromkeys(augmentations.by_parameter("vector"))
    params = augmentations.resolve("amplitude_scale", "vector", unset | {"high": 1.5}, {"low": 0.8})
    assert params == {"low": 0.8, "high": 1.5, "per_sample": False}
    assert augmentations.resolve("gaussian_noise", "vector", unset, {"low": 0.8}) == {"std": 0.1}


@pytest.mark.parametrize(
    "name, kind, given, message",
    [
        ("amplitude_scale", "vector", {"std": 0.5}, "<std> does not apply to augmentation amplitude_scale"),
        ("amplitude_scale", "vector", {"low": 2.0}, "<low> 2.0 is above <high> 1.2"),
        ("cutout", "image", {"box_min": 9, "box_max": 8}, "<box_min> 9 is above <box_max> 8"),
        ("random_conv", "image", {"kernel_size": 4}, "augmentation random_conv cannot run with {'kernel_size': 4}"),
        ("rotate", "image", {"p": 0.2}, "(it takes: nothing)"),
        ("cutout", "vector", {}, "is for image observations"),
    ],
)
def test_resolve_refuses_in_one_line_naming_each_parameter_by_its_label(name, kind, given, message):
    unset = dict.fromkeys(augmentations.by_parameter(kind))
    with pytest.raises(ValueError) as error:
        augmentations.resolve(name, kind, unset | given, {}, label=lambda param: f"<{param}>")
    assert message in str(error.value) and "\n" not in str(error.value)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize("name", augmentations.names("image"))
def test_image_augmentations_run_on_cuda(name):
    x = images().cuda()
    out = augmentations.make(name, "image")(x, torch.Generator(device="cuda").manual_seed(0))
    assert out.is_cuda and out.shape == x.shape
