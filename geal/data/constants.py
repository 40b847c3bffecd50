"""Names shared by every dataset of geal: affordances, object classes, the unseen splits.

One canonical spelling is used everywhere inside geal: object classes and affordances are lowercase
with no spaces or underscores ("trashcan", "storagefurniture", "wrapgrasp"). The real files spell
them differently (PIAD writes "Bag" and "TrashCan", LASO writes "bag" and sometimes "wrap_grasp");
:func:`canonical_class` and :func:`canonical_affordance` map any of those spellings to the canonical
one and reject names that are not part of PIAD/LASO.
"""

# The 17 soft-score columns of a PIAD point file, in file order (after `shape_id class x y z`).
PIAD_AFFORDANCES = (
    "grasp", "contain", "lift", "open", "lay", "sit", "support", "wrapgrasp", "pour", "move",
    "display", "push", "listen", "wear", "press", "cut", "stab",
)

# LASO's 18 affordance names: PIAD's 17 plus "pull".
LASO_AFFORDANCES = (
    "grasp", "contain", "lift", "open", "lay", "sit", "support", "wrapgrasp", "pour", "move",
    "display", "push", "pull", "listen", "wear", "press", "cut", "stab",
)

# How LASO's files spell affordances that differ from the canonical name (its anno pickles and
# Affordance-Question.csv write "wrap_grasp"); writers use these so the release's own loader reads
# geal's files too.
LASO_AFFORDANCE_SPELLING = {"wrapgrasp": "wrap_grasp"}

# The 23 object classes of PIAD and LASO (canonical spelling).
OBJECT_CLASSES = (
    "bag", "bed", "bottle", "bowl", "chair", "clock", "dishwasher", "display", "door", "earphone",
    "faucet", "hat", "keyboard", "knife", "laptop", "microwave", "mug", "refrigerator", "scissors",
    "storagefurniture", "table", "trashcan", "vase",
)

# How PIAD spells each class in file names and the class column.
PIAD_CLASS_NAMES = {
    "bag": "Bag", "bed": "Bed", "bottle": "Bottle", "bowl": "Bowl", "chair": "Chair",
    "clock": "Clock", "dishwasher": "Dishwasher", "display": "Display", "door": "Door",
    "earphone": "Earphone", "faucet": "Faucet", "hat": "Hat", "keyboard": "Keyboard",
    "knife": "Knife", "laptop": "Laptop", "microwave": "Microwave", "mug": "Mug",
    "refrigerator": "Refrigerator", "scissors": "Scissors",
    "storagefurniture": "StorageFurniture", "table": "Table", "trashcan": "TrashCan", "vase": "Vase",
}

# Words for a class inside a natural-language question ("Where would you sit on this trash can?").
CLASS_PHRASES = {name: name for name in OBJECT_CLASSES}
CLASS_PHRASES.update({"trashcan": "trash can", "storagefurniture": "storage furniture"})

# PIAD-Unseen: these object classes never appear in training; its test set holds only them.
PIAD_UNSEEN_CLASSES = ("bed", "dishwasher", "microwave", "scissors", "vase", "laptop")

# LASO-Unseen as GEAL defines it (SPEC §5): these (object, affordance) pairs are removed from the
# training (and, in geal, validation) split; the unseen test set is the test samples of these pairs.
LASO_UNSEEN_PAIRS = frozenset(
    [("microwave", "contain"), ("vase", "contain"), ("mug", "contain"), ("trashcan", "contain"),
     ("scissors", "cut"),
     ("display", "display"), ("laptop", "display"),
     ("mug", "grasp"), ("scissors", "grasp"), ("earphone", "grasp"), ("hat", "grasp"),
     ("table", "move"),
     ("microwave", "open"), ("trashcan", "open"), ("door", "open"), ("bottle", "open"),
     ("mug", "pour"), ("trashcan", "pour"), ("vase", "pour"),
     ("keyboard", "press"),
     ("scissors", "stab"),
     ("chair", "support"), ("bed", "support"),
     ("vase", "wrapgrasp"), ("mug", "wrapgrasp")]
)

SPLITS = ("train", "val", "test")
SETTINGS = ("seen", "unseen")

# Number of points per cloud in the real releases (corrupted sets may hold other counts).
POINTS_PER_OBJECT = 2048
NUM_QUESTIONS = 15  # Question0 .. Question14


def _squash(name: str) -> str:
    return "".join(ch for ch in str(name).strip().lower() if ch not in " _-")


_CLASS_LOOKUP = {_squash(name): name for name in OBJECT_CLASSES}
_AFFORDANCE_LOOKUP = {_squash(name): name for name in LASO_AFFORDANCES}


def canonical_class(name: str) -> str:
    """Map any spelling of a PIAD/LASO object class to geal's canonical lowercase name.

    Args:
        name: e.g. "Bag", "bag", "TrashCan", "trash_can", "Storage Furniture".

    Returns:
        The canonical name, e.g. "trashcan".

    Raises:
        ValueError: the name is not one of the 23 classes.
    """
    key = _squash(name)
    if key not in _CLASS_LOOKUP:
        raise ValueError(f"unknown object class {name!r}; expected one of {', '.join(OBJECT_CLASSES)}")
    return _CLASS_LOOKUP[key]


def canonical_affordance(name: str) -> str:
    """Map any spelling of an affordance ("wrap_grasp", "Grasp") to its canonical name.

    Raises:
        ValueError: the name is not one of LASO's 18 affordances.
    """
    key = _squash(name)
    if key not in _AFFORDANCE_LOOKUP:
        raise ValueError(f"unknown affordance {name!r}; expected one of {', '.join(LASO_AFFORDANCES)}")
    return _AFFORDANCE_LOOKUP[key]


def laso_affordance_spelling(name: str) -> str:
    """The spelling LASO's files use for an affordance ("wrapgrasp" -> "wrap_grasp")."""
    canonical = canonical_affordance(name)
    return LASO_AFFORDANCE_SPELLING.get(canonical, canonical)


def check_split(split: str) -> str:
    """Return ``split`` if it is train/val/test, else raise ValueError naming the argument."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
    return split


def check_setting(setting: str) -> str:
    """Return ``setting`` if it is seen/unseen, else raise ValueError naming the argument."""
    if setting not in SETTINGS:
        raise ValueError(f"setting must be one of {', '.join(SETTINGS)}, got {setting!r}")
    return setting
