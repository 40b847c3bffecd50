"""Soft per-point affordance labels of geal-synth.

Each (class, affordance) pair names the parts that carry the affordance. A point's score is
exp(-d² / (2 s²)) · (1 + n·n')/2, d its distance to the nearest sampled point of those parts (so
the parts themselves score 1), s a fraction of the object's radius, n and n' the surface normals at
the point and at that nearest part point: the labels fall off smoothly from the part like
3D-AffordanceNet's propagated labels, but do not leak through thin walls (the inside of a mug is
4 mm from its outside, and "contain" must not mark the outside that "wrapgrasp" marks). Scores below 0.01 are set to 0, so affordances a
part does not carry are exactly zero far from it (and PIAD's "any positive score" rule selects the
pairs below).
"""
import numpy as np
from scipy.spatial import cKDTree

# class -> affordance -> parts that carry it
AFFORDANCE_PARTS = {
    "mug": {"grasp": ("handle",), "contain": ("interior",), "pour": ("rim",), "wrapgrasp": ("body",)},
    "bottle": {"grasp": ("neck",), "open": ("cap", "mouth"), "pour": ("mouth",), "wrapgrasp": ("body",)},
    "bowl": {"contain": ("interior",), "pour": ("rim",), "wrapgrasp": ("body",)},
    "chair": {"sit": ("seat_top",), "support": ("backrest",), "move": ("back_top",)},
    "table": {"support": ("top_surface",), "move": ("top_edge",)},
    "knife": {"grasp": ("handle",), "cut": ("blade",), "stab": ("tip",)},
    "scissors": {"grasp": ("handle",), "cut": ("blade",), "stab": ("tip",)},
    "bag": {"grasp": ("handle", "handle_top"), "lift": ("handle_top",), "contain": ("opening",)},
    "door": {"open": ("handle",), "push": ("push_plate",)},
    "laptop": {"display": ("screen",), "press": ("keys",), "open": ("lid_edge",)},
    "hat": {"wear": ("crown", "band"), "grasp": ("brim",)},
    "earphone": {"listen": ("ear_cup",), "grasp": ("headband",)},
    "faucet": {"open": ("lever",), "grasp": ("spout", "nozzle")},
    "display": {"display": ("screen",)},
    "vase": {"contain": ("interior",), "pour": ("rim",), "wrapgrasp": ("body",)},
    "trashcan": {"contain": ("interior",), "open": ("lid",), "pour": ("rim",), "press": ("pedal",)},
    "bed": {"lay": ("mattress_top",), "sit": ("mattress_side",), "support": ("frame",)},
    "microwave": {"open": ("door_handle",), "contain": ("cavity",), "press": ("buttons",)},
    "keyboard": {"press": ("keys",)},
    "dishwasher": {"open": ("door_handle",), "contain": ("interior",)},
    "refrigerator": {"open": ("door_handle",), "contain": ("interior",)},
    "storagefurniture": {"open": ("drawer_handle",), "contain": ("interior",)},
    "clock": {"display": ("dial", "hands")},
}

# Parts that play one role under different names in different classes: a door's handle and a
# fridge's door handle are both the grip that opens a door; a microwave's cavity and a bowl's interior
# both hold the contents; a clock's dial and a monitor's screen are both the flat face that shows
# something. Names not listed are their own role.
PART_ROLES = {"door_handle": "handle", "drawer_handle": "handle",
              "cavity": "interior",
              "screen": "display_face", "dial": "display_face"}


def part_role(part: str) -> str:
    """The role of a geal-synth part name (itself unless PART_ROLES says otherwise)."""
    return PART_ROLES.get(part, part)


SIGMA_FRACTION = 0.06  # label fall-off s, as a fraction of the object's radius
# Small controls on big objects (a door handle is 0.5 % of a door's area) get a wider fall-off, the
# way annotators mark the region around a handle, not the handle alone.
SIGMA_OVERRIDES = {("door", "open"): 0.1, ("microwave", "open"): 0.08, ("microwave", "press"): 0.08,
                   ("trashcan", "press"): 0.08, ("refrigerator", "open"): 0.08,
                   ("storagefurniture", "open"): 0.08, ("dishwasher", "open"): 0.08}
ZERO_BELOW = 0.01


def soft_scores(points, normals, part_names, point_part, parts, sigma_fraction=SIGMA_FRACTION):
    """Soft score of every point for one affordance carried by ``parts``.

    Args:
        points: float [N, 3].
        normals: float [N, 3] unit surface normals.
        part_names: names indexed by ``point_part``.
        point_part: int [N], each point's part.
        parts: names of the parts carrying the affordance.

    Returns:
        float32 [N] in [0, 1].

    Raises:
        ValueError: none of ``parts`` received a point (the part is missing from the object).
    """
    wanted = [index for index, name in enumerate(part_names) if name in parts]
    on_parts = np.isin(point_part, wanted)
    source, source_normals = points[on_parts], normals[on_parts]
    if len(source) == 0:
        raise ValueError(f"no sampled point lies on parts {parts}; have {part_names}")
    radius = float(np.linalg.norm(points - points.mean(axis=0), axis=1).max())
    sigma = sigma_fraction * radius
    # beyond this distance the score is below ZERO_BELOW anyway: bounding the search saves time
    reach = sigma * np.sqrt(2.0 * np.log(1.0 / ZERO_BELOW))
    # only points off the parts need a search (the parts score 1); an unbalanced tree builds faster
    others = np.flatnonzero(~on_parts)
    tree = cKDTree(source, balanced_tree=False, compact_nodes=False)
    distance, nearest = tree.query(points[others], k=1, distance_upper_bound=reach)
    found = np.isfinite(distance)
    others, distance, nearest = others[found], distance[found], nearest[found]
    scores = np.zeros(len(points), dtype=np.float32)
    facing = (1.0 + np.einsum("ij,ij->i", normals[others], source_normals[nearest])) / 2.0
    scores[others] = np.exp(-(distance ** 2) / (2.0 * sigma ** 2)) * facing
    scores[on_parts] = 1.0
    scores[scores < ZERO_BELOW] = 0.0
    return scores


def trained_part_analogues(object_class: str, affordance: str, held_out=None) -> list:
    """The classes that teach a held-out pair's part: those whose *trained* pair of the same
    affordance is carried by a part of the same role (mug/grasp "handle" <- knife/grasp "handle";
    door/open "handle" <- refrigerator/open "door_handle"; see PART_ROLES).

    A part of one role is the same kind of thing in every class (a handle, a rim, an interior), and
    is often built from the same primitive (the mug's and the bag's handles are both torus arcs), so
    a held-out pair with an analogue can be learned from shape plus the affordance word. One without
    cannot, whatever the model: hat/grasp is the brim, while every trained "grasp" is a handle, a
    neck or a spout; chair/support is the backrest, while the only trained "support" is a table top.
    The unseen split mixes both kinds, and a mean over it hides which is which.

    Args:
        object_class, affordance: a pair of AFFORDANCE_PARTS.
        held_out: the pairs removed from training (default: LASO_UNSEEN_PAIRS).

    Returns:
        sorted class names (empty when the pair has no analogue).

    Raises:
        KeyError: the pair is not a geal-synth pair.
    """
    if held_out is None:
        from geal.data.constants import LASO_UNSEEN_PAIRS as held_out
    if affordance not in AFFORDANCE_PARTS.get(object_class, {}):
        raise KeyError(f"({object_class!r}, {affordance!r}) is not a geal-synth pair")
    roles = {part_role(part) for part in AFFORDANCE_PARTS[object_class][affordance]}
    return sorted(other for other, table in AFFORDANCE_PARTS.items()
                  if other != object_class and (other, affordance) not in held_out
                  and roles & {part_role(part) for part in table.get(affordance, ())})
