"""Random people: Anny phenotypes and clothing-like appearance per body region.

Regions come from each vertex's dominant Anny bone: skin (face, neck, hands; forearms with short sleeves,
shins with shorts), hair (top and back of the head), shirt (torso, upper arms, forearms with long sleeves),
trousers (hips, thighs, shins) and shoes (feet and toes). Each region gets a colour and a pattern (stripes,
checks or melange noise over the rest-pose surface), so people differ between sequences and look dressed.
"""

from dataclasses import dataclass

import numpy as np
import torch

from monocap.body.anny_body import AnnyBody

SKIN_TONES = np.array(
    [
        [0.96, 0.80, 0.69],
        [0.90, 0.72, 0.58],
        [0.78, 0.57, 0.44],
        [0.62, 0.43, 0.31],
        [0.45, 0.30, 0.22],
        [0.32, 0.21, 0.15],
    ]
)
HAIR_COLOURS = np.array([[0.08, 0.06, 0.05], [0.25, 0.16, 0.09], [0.55, 0.38, 0.2], [0.8, 0.7, 0.5], [0.6, 0.6, 0.6]])


@dataclass(frozen=True)
class Person:
    """A sampled person. shape: (6,) Anny phenotypes; colors: (V, 3) per-vertex albedo; the rest describe it."""

    shape: np.ndarray
    colors: np.ndarray
    long_sleeves: bool
    shorts: bool


def sample_phenotype(rng: np.random.Generator) -> np.ndarray:
    """(6,) gender, age (teens to elders), muscle, weight, height, proportions, in Anny's [0, 1] units."""
    gender = rng.uniform(0, 1)
    age = rng.uniform(0.45, 1.0)  # Anny's age axis: 0 baby, 1/3 child, 2/3 young adult, 1 old; 0.45-0.55 teens
    muscle = rng.uniform(0.2, 0.8)
    weight = rng.uniform(0.2, 0.8)
    height = rng.uniform(0.25, 0.8)
    proportions = rng.uniform(0.3, 0.7)
    return np.array([gender, age, muscle, weight, height, proportions])


def _pattern(rng: np.random.Generator, rest: np.ndarray) -> np.ndarray:
    """(V,) multiplicative pattern in about [0.75, 1.1] over rest-pose positions (metres)."""
    kind = rng.integers(4)
    if kind == 0:  # horizontal stripes
        period = rng.uniform(0.02, 0.08)
        return 0.85 + 0.2 * (np.sin(2 * np.pi * rest[:, 1] / period) > 0)
    if kind == 1:  # checks
        period = rng.uniform(0.03, 0.1)
        cells = np.floor(rest[:, 0] / period) + np.floor(rest[:, 1] / period)
        return 0.85 + 0.2 * (cells % 2)
    freq = rng.uniform(20, 60, size=3)
    phase = rng.uniform(0, 2 * np.pi, size=3)
    noise = sum(np.sin(freq[i] * rest[:, i] + phase[i]) for i in range(3)) / 3
    return 0.95 + (0.12 if kind == 2 else 0.04) * noise


def sample_person(model: AnnyBody, rng: np.random.Generator) -> Person:
    shape = sample_phenotype(rng)
    rest = model(model.zero_pose(1), torch.as_tensor(shape[None], dtype=model.dtype), with_vertices=True)
    verts = rest.vertices[0].detach().cpu().numpy().astype(np.float64)
    kp = rest.keypoints[0].detach().cpu().numpy()
    bones = model.vertex_bone_labels()
    long_sleeves, shorts = bool(rng.uniform() < 0.6), bool(rng.uniform() < 0.25)

    def has(*parts: str) -> np.ndarray:
        return np.array([any(b.startswith(p) for p in parts) for b in bones])

    head = has("head", "neck", "eye")
    hands = has("wrist", "finger", "metacarpal")
    forearm = has("lowerarm")
    torso = has("spine", "clavicle", "shoulder", "upperarm")
    hips = has("root", "pelvis", "upperleg")
    shins = has("lowerleg")
    feet = has("foot", "toe")
    eye_y = kp[1, 1]
    nose_z = kp[0, 2]
    hair = head & ((verts[:, 1] > eye_y + 0.045) | ((verts[:, 1] > eye_y - 0.06) & (verts[:, 2] < nose_z - 0.09)))

    skin = SKIN_TONES[rng.integers(len(SKIN_TONES))] * rng.uniform(0.95, 1.05, 3)
    shirt = rng.uniform(0.05, 0.95, 3)
    trousers = rng.choice([np.array([0.12, 0.16, 0.3]), np.array([0.1, 0.1, 0.1]), rng.uniform(0.1, 0.7, 3)])
    shoes = rng.choice([np.array([0.9, 0.9, 0.9]), np.array([0.08, 0.08, 0.08]), rng.uniform(0.1, 0.8, 3)])
    colors = np.tile(skin, (len(verts), 1))
    colors[torso | (forearm & long_sleeves)] = shirt * _pattern(rng, verts)[torso | (forearm & long_sleeves), None]
    legs = hips | (shins & (not shorts))
    colors[legs] = trousers * _pattern(rng, verts)[legs, None]
    colors[feet] = shoes
    colors[hair] = HAIR_COLOURS[rng.integers(len(HAIR_COLOURS))]
    colors[hands | (head & ~hair)] = skin
    return Person(shape=shape, colors=np.clip(colors, 0, 1), long_sleeves=long_sleeves, shorts=shorts)
