"""Questions per (object, affordance) pair: LASO's Affordance-Question.csv and built-in templates.

The CSV has columns Object, Affordance, Question0 .. Question14. Training draws one of Question1..14
at random; evaluation always asks Question0 (so evaluation is deterministic and tested with a wording
that training never draws). PIAD ships no
questions, so its samples reuse a question of the same pair: from a CSV in the dataset folder when
there is one, else from :data:`TEMPLATES` below.
"""
import csv
import io
from pathlib import Path


from geal.data.constants import (CLASS_PHRASES, NUM_QUESTIONS, canonical_affordance, canonical_class,
                                 laso_affordance_spelling)
from geal.atomic import atomic_write

QUESTION_CSV = "Affordance-Question.csv"

# 15 differently worded questions per affordance; "{obj}" is the object's phrase ("trash can").
TEMPLATES = {
    "grasp": [
        "Where would you grasp this {obj}?", "Which part of the {obj} should I hold to pick it up?",
        "Point to the part of the {obj} that your fingers would close around.",
        "If you wanted to grab the {obj}, where would your hand go?",
        "Show me where the {obj} is meant to be gripped.", "Where can I take hold of the {obj}?",
        "Which region of this {obj} is made for grasping?",
        "Where is the best place to seize the {obj} with one hand?",
        "Highlight the grip area of the {obj}.", "What part of the {obj} do people usually hold?",
        "To carry the {obj} safely, where should I grab it?",
        "Where would a robot gripper close on this {obj}?",
        "Find the part of the {obj} designed for a hand to hold.",
        "Where do you hold a {obj} when you use it?", "Which part of the {obj} affords grasping?"],
    "contain": [
        "Where can this {obj} hold things?", "Which part of the {obj} would contain liquid or items?",
        "Where would you put something inside the {obj}?", "Show the inside of the {obj} that stores things.",
        "Where does the {obj} keep its contents?", "Which region of the {obj} is the container?",
        "If I fill the {obj}, where does the content go?", "Point to the cavity of the {obj}.",
        "Where is the storage space of this {obj}?", "Which surface of the {obj} touches what it holds?",
        "Highlight the part of the {obj} that can be filled.",
        "Where would water sit if you poured it into the {obj}?",
        "What part of the {obj} affords containing?", "Where can I place objects within the {obj}?",
        "Find the hollow of the {obj} used for holding things."],
    "lift": [
        "Where would you lift this {obj} from?", "Which part of the {obj} should I pull up to raise it?",
        "Show where to take the {obj} to lift it off the ground.", "Where do I hold the {obj} to raise it?",
        "Point to the part of the {obj} used for lifting.", "How would you pick up the {obj}; where do you hold it?",
        "Which region of the {obj} takes the load when lifted?", "Where is the lifting point of the {obj}?",
        "Highlight what you would grab to hoist the {obj}.", "If I had to raise the {obj}, where would I hold it?",
        "Which part of the {obj} affords lifting?", "Where should a hook catch the {obj} to lift it?",
        "Find the spot on the {obj} meant for lifting it up.", "Where can this {obj} be lifted by hand?",
        "To raise the {obj} above the table, where do you grip?"],
    "open": [
        "Where would you open this {obj}?", "Which part of the {obj} do I move to open it?",
        "Show me how to open the {obj}: which part do I use?", "Point to the part of the {obj} that opens.",
        "Where is the opening mechanism of the {obj}?", "To get inside the {obj}, what should I pull or turn?",
        "Which region of the {obj} affords opening?", "Highlight the part of the {obj} used to open it.",
        "Where do you act on the {obj} to open it?", "What would you grab to open the {obj}?",
        "Which part of the {obj} swings, lifts or twists open?", "Where is the lid or door of the {obj}?",
        "If the {obj} is closed, where do I open it?", "Find the part of the {obj} that gives access to its inside.",
        "Where would a hand go to open the {obj}?"],
    "lay": [
        "Where can a person lie on this {obj}?", "Which part of the {obj} would you lay down on?",
        "Show where to lie down on the {obj}.", "Point to the surface of the {obj} made for lying.",
        "Where would your back rest if you lay on the {obj}?", "Which region of the {obj} affords lying?",
        "Highlight where someone sleeps on the {obj}.", "Where do you stretch out on the {obj}?",
        "If I want to take a nap on the {obj}, where do I lie?", "Which part of the {obj} supports a lying body?",
        "Where would you place a pillow and lie on this {obj}?", "Find the lying surface of the {obj}.",
        "Where is the {obj} comfortable to lie on?", "What part of the {obj} is for laying down?",
        "Where can a body lie flat on the {obj}?"],
    "sit": [
        "Where would you sit on this {obj}?", "Which part of the {obj} is for sitting?",
        "Show me the seat of the {obj}.", "Point to where a person sits on the {obj}.",
        "Where does your bottom go on the {obj}?", "Which region of the {obj} affords sitting?",
        "If I want to sit down on the {obj}, where do I sit?", "Highlight the sitting surface of the {obj}.",
        "Where can someone take a seat on this {obj}?", "Which part of the {obj} carries a seated person?",
        "Find where to sit on the {obj}.", "Where is the {obj} meant to be sat on?",
        "To rest my legs, where do I sit on the {obj}?", "What part of the {obj} do you sit on?",
        "Where would a guest sit on this {obj}?"],
    "support": [
        "Which part of this {obj} supports things?", "Where can I put something down on the {obj}?",
        "Show the surface of the {obj} that bears weight.", "Point to the supporting part of the {obj}.",
        "Where would a cup stand safely on the {obj}?", "Which region of the {obj} affords support?",
        "Highlight where the {obj} holds weight up.", "Where can I lean or rest on the {obj}?",
        "Which part of the {obj} would carry a load placed on it?", "Find the support surface of the {obj}.",
        "Where does the {obj} support an object or a person?", "Where would you rest your back or items on the {obj}?",
        "What part of the {obj} is built to support?", "Where can the {obj} take weight?",
        "Where would you place books on this {obj}?"],
    "wrapgrasp": [
        "Where would you wrap your hand around this {obj}?", "Which part of the {obj} do I hold with my whole hand?",
        "Show where to wrap your fingers around the {obj}.", "Point to the body of the {obj} you would clasp.",
        "Where do you encircle the {obj} with your palm?", "Which region of the {obj} affords a wrap grasp?",
        "Highlight where a full-hand grip goes on the {obj}.", "Where would your palm touch the {obj} when holding it?",
        "If I clutch the {obj}, where do my fingers wrap?", "Which part of the {obj} fits in a closed hand?",
        "Find the surface of the {obj} for wrapping a hand around.", "Where can I hug the {obj} with my hand?",
        "Where is the {obj} held by wrapping the hand around it?", "What part of the {obj} would you clasp tightly?",
        "Where should I wrap my grip on the {obj}?"],
    "pour": [
        "Where would liquid pour out of this {obj}?", "Which part of the {obj} do you pour from?",
        "Show me where the {obj} lets its content flow out.", "Point to the pouring edge of the {obj}.",
        "If I tilt the {obj}, where does the content leave it?", "Which region of the {obj} affords pouring?",
        "Highlight the spout or rim of the {obj}.", "Where does water run off the {obj} when poured?",
        "Which part of the {obj} guides a pour?", "Find the opening of the {obj} used for pouring.",
        "Where would you pour from on the {obj}?", "Where is the lip of the {obj}?",
        "What part of the {obj} is for pouring?", "To empty the {obj}, where does it pour?",
        "Where should I aim the {obj} when pouring?"],
    "move": [
        "Where would you push or pull this {obj} to move it?", "Which part of the {obj} do I hold to move it?",
        "Show where to take the {obj} to shift it.", "Point to the part of the {obj} used to move it around.",
        "Where do I grab the {obj} to drag it across the room?", "Which region of the {obj} affords moving?",
        "Highlight where to hold the {obj} when relocating it.", "Where should I apply force to move the {obj}?",
        "If I need to slide the {obj}, where do I hold it?", "Find the part of the {obj} to move it by.",
        "Where would two people hold the {obj} to carry it away?", "Where is the {obj} moved from?",
        "What part of the {obj} helps move it?", "To rearrange the room, where do I take the {obj}?",
        "Where can I move the {obj} from?"],
    "display": [
        "Where does this {obj} show images?", "Which part of the {obj} displays content?",
        "Show me the screen of the {obj}.", "Point to the display area of the {obj}.",
        "Where would you look to see what the {obj} shows?", "Which region of the {obj} affords display?",
        "Highlight the part of the {obj} that lights up with pictures.", "Where is the picture shown on the {obj}?",
        "Which surface of the {obj} do you watch?", "Find the viewing surface of the {obj}.",
        "Where would a video play on the {obj}?", "Where is the panel of the {obj} that shows information?",
        "What part of the {obj} is for displaying?", "To read the {obj}, where do I look?",
        "Where can I see the output of the {obj}?"],
    "push": [
        "Where would you push this {obj}?", "Which part of the {obj} do I press my palm against to push it?",
        "Show where to push the {obj}.", "Point to the part of the {obj} you would push.",
        "Where do I apply force to push the {obj} away?", "Which region of the {obj} affords pushing?",
        "Highlight the push surface of the {obj}.", "If I shove the {obj}, where do my hands go?",
        "Which part of the {obj} is meant to be pushed?", "Find where to push on the {obj}.",
        "Where would you lean to push the {obj}?", "Where can the {obj} be pushed from?",
        "What part of the {obj} do you push?", "To push the {obj} open or away, where do I press?",
        "Where should my hand push on the {obj}?"],
    "pull": [
        "Where would you pull this {obj}?", "Which part of the {obj} do I pull?",
        "Show where to pull the {obj}.", "Point to the part of the {obj} to pull on.",
        "Where do I hook my fingers to pull the {obj}?", "Which region of the {obj} affords pulling?",
        "Highlight the pull handle of the {obj}.", "If I pull the {obj} toward me, where do I hold it?",
        "Which part of the {obj} is meant to be pulled?", "Find where to pull on the {obj}.",
        "Where would you tug the {obj}?", "Where can the {obj} be pulled from?",
        "What part of the {obj} do you pull?", "To draw the {obj} closer, where do I grab?",
        "Where should my hand pull on the {obj}?"],
    "listen": [
        "Where does sound come out of this {obj}?", "Which part of the {obj} goes over your ears?",
        "Show where you listen with the {obj}.", "Point to the part of the {obj} you listen through.",
        "Where do your ears touch the {obj}?", "Which region of the {obj} affords listening?",
        "Highlight the speakers of the {obj}.", "Where would music play from the {obj}?",
        "Which part of the {obj} do you put on your ears?", "Find the ear cups of the {obj}.",
        "Where is the sound produced on the {obj}?", "Where should the {obj} sit on my ears?",
        "What part of the {obj} is for listening?", "To hear the {obj}, where do I put my ear?",
        "Where does the {obj} deliver sound?"],
    "wear": [
        "Where would this {obj} be worn?", "Which part of the {obj} goes on your body?",
        "Show where the {obj} touches your head when worn.", "Point to the part of the {obj} you put on.",
        "Where does the {obj} fit on a person?", "Which region of the {obj} affords wearing?",
        "Highlight the part of the {obj} your head goes into.", "If I wear the {obj}, which part covers me?",
        "Which part of the {obj} sits on the wearer?", "Find the wearable part of the {obj}.",
        "Where do you put the {obj} on?", "Where is the {obj} in contact with the body?",
        "What part of the {obj} is for wearing?", "To put on the {obj}, what part do I fit?",
        "Where does the {obj} rest when worn?"],
    "press": [
        "Where would you press on this {obj}?", "Which part of the {obj} has buttons or keys?",
        "Show me what to press on the {obj}.", "Point to the keys of the {obj}.",
        "Where do your fingertips push on the {obj}?", "Which region of the {obj} affords pressing?",
        "Highlight the buttons of the {obj}.", "If I want to operate the {obj}, where do I press?",
        "Which part of the {obj} is pressed to use it?", "Find the controls of the {obj}.",
        "Where would you type or click on the {obj}?", "Where is the button area of the {obj}?",
        "What part of the {obj} do you press?", "To switch the {obj} on, where do I press?",
        "Where should a finger press the {obj}?"],
    "cut": [
        "Where would this {obj} cut something?", "Which part of the {obj} is sharp enough to cut?",
        "Show the cutting edge of the {obj}.", "Point to the blade of the {obj}.",
        "Where does the {obj} slice through material?", "Which region of the {obj} affords cutting?",
        "Highlight the part of the {obj} you cut with.", "If I cut paper with the {obj}, what part touches it?",
        "Which part of the {obj} should never touch your fingers because it cuts?", "Find the blade of the {obj}.",
        "Where would you slice bread with the {obj}?", "Where is the sharp edge of the {obj}?",
        "What part of the {obj} is for cutting?", "To cut with the {obj}, which part do I use?",
        "Where does the {obj} cut?"],
    "stab": [
        "Where would this {obj} stab?", "Which part of the {obj} pierces things?",
        "Show the pointed tip of the {obj}.", "Point to the part of the {obj} that punctures.",
        "Where does the {obj} poke into material?", "Which region of the {obj} affords stabbing?",
        "Highlight the sharp point of the {obj}.", "If I pierce something with the {obj}, what part goes in first?",
        "Which part of the {obj} is used to stab?", "Find the tip of the {obj}.",
        "Where would the {obj} puncture a surface?", "Where is the point of the {obj}?",
        "What part of the {obj} is for stabbing?", "To prick something with the {obj}, which part do I use?",
        "Where does the {obj} stab?"],
}


def template_questions(object_class: str, affordance: str) -> list:
    """Return the 15 built-in questions (Question0..14) for one pair."""
    object_class, affordance = canonical_class(object_class), canonical_affordance(affordance)
    phrase = CLASS_PHRASES[object_class]
    return [template.format(obj=phrase) for template in TEMPLATES[affordance]]


def read_question_csv(path) -> dict:
    """Read an ``Affordance-Question.csv`` (columns Object, Affordance, Question0..Question14).

    Args:
        path: the CSV file.

    Returns:
        dict (object_class, affordance) -> list of 15 questions, canonical names.

    Raises:
        FileNotFoundError: the file is missing.
        ValueError: bytes that are not UTF-8, missing columns, a wrong number of cells, an empty
            question, or an unknown object/affordance name; the message names the file and line.
            A UTF-8 byte-order mark (as spreadsheet programs write) is skipped.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"question file not found: {path}")
    wanted = ["Object", "Affordance"] + [f"Question{k}" for k in range(NUM_QUESTIONS)]
    table = {}
    with open(path, "rb") as handle:
        raw = handle.read()
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as error:
        line = raw[:error.start].count(b"\n") + 1
        column = error.start - (raw.rfind(b"\n", 0, error.start) + 1) + 1
        raise ValueError(f"{path}:{line}: not UTF-8 text (byte 0x{raw[error.start]:02x} at column {column}); "
                         f"save the file as UTF-8") from None
    with io.StringIO(text, newline="") as handle:
        reader = csv.reader(handle)
        header = next(reader, None)
        if header is None:
            raise ValueError(f"{path}: empty file, expected a header {','.join(wanted)}")
        header = [cell.strip() for cell in header]
        missing = [name for name in wanted if name not in header]
        if missing:
            raise ValueError(f"{path}:1: missing column(s) {', '.join(missing)}")
        columns = [header.index(name) for name in wanted]
        for row in reader:
            line = reader.line_num
            if not any(cell.strip() for cell in row):
                continue
            if len(row) != len(header):
                raise ValueError(f"{path}:{line}: expected {len(header)} cells, got {len(row)}")
            cells = [row[index].strip() for index in columns]
            try:
                key = (canonical_class(cells[0]), canonical_affordance(cells[1]))
            except ValueError as error:
                raise ValueError(f"{path}:{line}: {error}") from None
            if not all(cells[2:]):
                raise ValueError(f"{path}:{line}: empty question for pair {key}")
            table[key] = cells[2:]
    return table


def write_question_csv(path, table: dict) -> Path:
    """Write a question table as ``Affordance-Question.csv`` (atomically), names spelled as LASO does.

    Args:
        path: destination CSV file.
        table: dict (object_class, affordance) -> list of 15 questions.
    """
    path = Path(path)
    header = ["Object", "Affordance"] + [f"Question{k}" for k in range(NUM_QUESTIONS)]
    with atomic_write(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        for (object_class, affordance), questions in sorted(table.items()):
            if len(questions) != NUM_QUESTIONS:
                raise ValueError(f"pair {(object_class, affordance)}: expected {NUM_QUESTIONS} questions, "
                                 f"got {len(questions)}")
            writer.writerow([canonical_class(object_class), laso_affordance_spelling(affordance), *questions])
    return path


class QuestionBank:
    """Chooses the question for a sample by the rules of SPEC §5.

    Args:
        table: dict (object_class, affordance) -> 15 questions (from a CSV); pairs missing from it
            fall back to the built-in templates.
    """

    def __init__(self, table=None):
        self.table = dict(table or {})

    def questions(self, object_class: str, affordance: str) -> list:
        """All 15 questions of a pair (CSV first, templates otherwise)."""
        key = (canonical_class(object_class), canonical_affordance(affordance))
        if key not in self.table:
            self.table[key] = template_questions(*key)
        return self.table[key]

    def pick(self, object_class: str, affordance: str, training: bool, rng=None) -> str:
        """Question0 for evaluation; a random one of Question1..14 for training.

        Args:
            rng: numpy Generator used when ``training`` (seeded by the caller per sample).
        """
        questions = self.questions(object_class, affordance)
        if not training:
            return questions[0]
        if rng is None:
            raise ValueError("rng is required when training=True")
        return questions[int(rng.integers(1, len(questions)))]
