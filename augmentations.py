"""Observation transformations f(s, v) for BAE, RAD and DrAC.

Pure, batched torch functions that run on the tensor's device, with no Python
loop over samples. Every sample draws its own parameters from ``generator``
(a ``torch.Generator`` on the same device), so a seeded generator gives the
same output.

Vector augmentations take float observations [B, D]. Image augmentations take
uint8 images [B, H, W, C] (channels last, as Procgen emits them) and return
uint8 images of the same shape.
"""

import functools
import inspect

import torch


def _uniform(shape, low, high, generator, device):
    return low + (high - low) * torch.rand(shape, generator=generator, device=device)


def _randint(low, high, shape, generator, device):
    """Integers in [low, high)."""
    return torch.randint(low, high, shape, generator=generator, device=device)


# Vector observations [B, D]


def amplitude_scale(obs, generator, low=0.6, high=1.2, per_sample=False):
    """RAD's random amplitude scaling: obs * z, z ~ U[low, high].

    z is drawn per element, as in the paper's code, or once per sample with
    ``per_sample=True``.
    """
    shape = (obs.shape[0],) + (1,) * (obs.dim() - 1) if per_sample else obs.shape
    return obs * _uniform(shape, low, high, generator, obs.device).to(obs.dtype)


def gaussian_noise(obs, generator, std=0.1):
    """obs + eps, eps ~ N(0, std^2) per element."""
    noise = torch.randn(obs.shape, generator=generator, device=obs.device, dtype=obs.dtype)
    return obs + std * noise


# Images [B, H, W, C] uint8


def _box_mask(top, left, height, width, image_height, image_width):
    """[B, H, W] bool, True inside each image's box (ends clipped to the image)."""
    rows = torch.arange(image_height, device=top.device)
    cols = torch.arange(image_width, device=top.device)
    in_rows = (rows >= top[:, None]) & (rows < (top + height)[:, None])
    in_cols = (cols >= left[:, None]) & (cols < (left + width)[:, None])
    return in_rows[:, :, None] & in_cols[:, None, :]


def cutout_color(images, generator, box_min=7, box_max=21, pivot_h=12, pivot_w=24):
    """RAD's Procgen Cutout Color: one box per image filled with one random colour.

    Box height h and width w are drawn in [box_min, box_max]; the box spans rows
    [pivot_h + h, pivot_h + 2h) and columns [pivot_w + w, pivot_w + 2w).
    """
    batch, height, width, channels = images.shape
    dev = images.device
    h = _randint(box_min, box_max + 1, (batch,), generator, dev)
    w = _randint(box_min, box_max + 1, (batch,), generator, dev)
    colour = _randint(0, 256, (batch, channels), generator, dev).to(torch.uint8)
    mask = _box_mask(pivot_h + h, pivot_w + w, h, w, height, width)
    return torch.where(mask[..., None], colour[:, None, None, :], images)


def cutout(images, generator, box_min=7, box_max=21):
    """A black box of random size [box_min, box_max] at a random place in each image."""
    batch, height, width, _ = images.shape
    dev = images.device
    h = _randint(box_min, box_max + 1, (batch,), generator, dev)
    w = _randint(box_min, box_max + 1, (batch,), generator, dev)
    top = (torch.rand(batch, generator=generator, device=dev) * (height - h + 1)).long()
    left = (torch.rand(batch, generator=generator, device=dev) * (width - w + 1)).long()
    mask = _box_mask(top, left, h, w, height, width)
    return images.masked_fill(mask[..., None], 0)


def random_crop(images, generator, pad=4):
    """Pad each image by ``pad`` pixels (edge replication) and crop back at a random offset."""
    batch, height, width, _ = images.shape
    dev = images.device
    dy = _randint(0, 2 * pad + 1, (batch, 1), generator, dev) - pad
    dx = _randint(0, 2 * pad + 1, (batch, 1), generator, dev) - pad
    rows = (torch.arange(height, device=dev) + dy).clamp(0, height - 1)
    cols = (torch.arange(width, device=dev) + dx).clamp(0, width - 1)
    index = torch.arange(batch, device=dev)[:, None, None]
    return images[index, rows[:, :, None], cols[:, None, :]]


def _luminance(images_float):
    weights = torch.tensor([0.299, 0.587, 0.114], device=images_float.device)
    return (images_float * weights).sum(-1, keepdim=True)


def grayscale(images, generator, p=0.3):
    """Each image turned to grey (ITU-R 601 luminance) with probability p."""
    chosen = torch.rand(images.shape[0], generator=generator, device=images.device) < p
    grey = _luminance(images.float()).round().to(torch.uint8).expand_as(images)
    return torch.where(chosen[:, None, None, None], grey, images)


def flip(images, generator, p=0.5):
    """Each image mirrored left-right with probability p."""
    chosen = torch.rand(images.shape[0], generator=generator, device=images.device) < p
    return torch.where(chosen[:, None, None, None], images.flip(2), images)


def rotate(images, generator):
    """Each image rotated by a random multiple of 90 degrees (square images)."""
    batch, height, width, _ = images.shape
    if height != width:
        raise ValueError(f"rotate needs square images, got {height}x{width}")
    quarter_turns = _randint(0, 4, (batch,), generator, images.device)
    rotations = torch.stack([torch.rot90(images, k, dims=(1, 2)) for k in range(4)])
    return rotations[quarter_turns, torch.arange(batch, device=images.device)]


def color_jitter(images, generator, brightness=0.4, contrast=0.4, saturation=0.4):
    """Per-image brightness, contrast and saturation factors drawn in [1 - s, 1 + s]."""
    batch = images.shape[0]
    dev = images.device
    shape = (batch, 1, 1, 1)
    x = images.float()
    x = x * _uniform(shape, 1 - brightness, 1 + brightness, generator, dev)
    mean_grey = _luminance(x).mean(dim=(1, 2, 3), keepdim=True)
    x = mean_grey + (x - mean_grey) * _uniform(shape, 1 - contrast, 1 + contrast, generator, dev)
    grey = _luminance(x)
    x = grey + (x - grey) * _uniform(shape, 1 - saturation, 1 + saturation, generator, dev)
    return x.clamp(0, 255).round().to(torch.uint8)


def random_conv(images, generator, kernel_size=3):
    """RAD's random convolution: each image through its own random C->C filter.

    Kernels are drawn from N(0, 1 / (C k^2)) (Xavier-style); one grouped
    convolution filters the whole batch.
    """
    if kernel_size % 2 == 0:
        raise ValueError(f"random_conv's kernel_size must be odd (it keeps the image size), got {kernel_size}")
    batch, height, width, channels = images.shape
    fan_in = channels * kernel_size * kernel_size
    kernels = (
        torch.randn(
            (batch * channels, channels, kernel_size, kernel_size),
            generator=generator,
            device=images.device,
        )
        / fan_in**0.5
    )
    x = images.permute(0, 3, 1, 2).reshape(1, batch * channels, height, width).float()
    y = torch.nn.functional.conv2d(x, kernels, padding=kernel_size // 2, groups=batch)
    y = y.reshape(batch, channels, height, width).permute(0, 2, 3, 1)
    return y.clamp(0, 255).round().to(torch.uint8)


AUGMENTATIONS = {
    "amplitude_scale": ("vector", amplitude_scale),
    "gaussian_noise": ("vector", gaussian_noise),
    "cutout_color": ("image", cutout_color),
    "random_crop": ("image", random_crop),
    "grayscale": ("image", grayscale),
    "flip": ("image", flip),
    "rotate": ("image", rotate),
    "cutout": ("image", cutout),
    "color_jitter": ("image", color_jitter),
    "random_conv": ("image", random_conv),
}


def names(kind):
    """The augmentation names for ``kind`` ("vector" or "image")."""
    return [name for name, (k, _) in AUGMENTATIONS.items() if k == kind]


# Each parameter's interval [low, high] where it is not [0, 1000], and the pairs (lower, upper) that must be ordered.
INTERVALS = {"p": (0, 1), "kernel_size": (1, 64)}  # kernels up to the 64 x 64 image
ORDERED_PARAMETERS = (("low", "high"), ("box_min", "box_max"))


def defaults(name):
    """{parameter: default} of augmentation ``name``, its parameters besides the input and the generator."""
    return {k: v.default for k, v in list(inspect.signature(AUGMENTATIONS[name][1]).parameters.items())[2:]}


def parameters(name):
    """The names of the parameters augmentation ``name`` takes besides the input and the generator."""
    return tuple(defaults(name))


def make(name, kind, **params):
    """The augmentation ``name`` as ``fn(x, generator)`` with ``params`` bound, checked against ``kind``.

    A parameter the augmentation does not take is refused: it would do nothing.
    """
    if name not in AUGMENTATIONS:
        raise ValueError(f"unknown augmentation '{name}' (choose from: {', '.join(names(kind))})")
    aug_kind, fn = AUGMENTATIONS[name]
    if aug_kind != kind:
        raise ValueError(
            f"augmentation '{name}' is for {aug_kind} observations, but these are {kind} "
            f"observations (choose from: {', '.join(names(kind))})"
        )
    unknown = [k for k in params if k not in parameters(name)]
    if unknown:
        raise ValueError(
            f"augmentation '{name}' takes no {', '.join(unknown)} "
            f"(it takes: {', '.join(parameters(name)) or 'nothing'})"
        )
    return functools.partial(fn, **params)


def by_parameter(kind):
    """{parameter: {augmentation: its default}} of ``kind``'s augmentations, in their order."""
    table = {}
    for name in names(kind):
        for param, default in defaults(name).items():
            table.setdefault(param, {})[name] = default
    return table


def resolve(name, kind, given, own_defaults, label=str):
    """The parameters augmentation ``name`` runs with: ``given`` {parameter: value, None where unset}, an unset one
    own_defaults' (a method's), else the augmentation's. ValueError for a given parameter ``name`` does not take, an
    unordered range, or parameters it cannot run with (tried on a small batch), each parameter named by label()."""
    make(name, kind)
    takes = defaults(name)
    for param, value in given.items():
        if value is not None and param not in takes:
            taken = ", ".join(map(label, takes)) or "nothing"
            raise ValueError(f"{label(param)} does not apply to augmentation {name} (it takes: {taken})")
    params = {p: own_defaults.get(p, default) if given.get(p) is None else given[p] for p, default in takes.items()}
    for low, high in ORDERED_PARAMETERS:
        if low in params and params[low] > params[high]:
            raise ValueError(f"{label(low)} {params[low]} is above {label(high)} {params[high]}")
    probe = torch.zeros((2, 64, 64, 3), dtype=torch.uint8) if kind == "image" else torch.ones((2, 3))
    try:
        make(name, kind, **params)(probe, torch.Generator().manual_seed(0))
    except (ValueError, RuntimeError) as e:
        raise ValueError(f"augmentation {name} cannot run with {params}: {e}".splitlines()[0]) from None
    return params
