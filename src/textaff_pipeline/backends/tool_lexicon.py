"""The tool lexicon: canonical tool names with their synonyms, and how verbs relate to tools.

Facts it is built from:
- EPIC-KITCHENS-100 noun classes (`EPIC_100_noun_classes_v2.csv`): the categories cutlery,
  utensils, cleaning equipment and material, and the towel / kitchen-towel / napkin classes of
  materials give the kitchen tools and their instances (e.g. the class `sponge` holds scourer,
  scrubber, steel wool; `cloth` holds rag, dishcloth; `spoon` holds teaspoon, scoop, stirrer,
  "food spade"; `tongs` holds "wooden device"). Names are written as plain English (the class
  key `peeler:potato` becomes "peeler").
- EPIC-KITCHENS-100 verb classes (`EPIC_100_verb_classes.csv`) give the verbs and their
  instances (cut: chop, slice, dice, halve; mix: stir, whisk, beat; scoop: spoon, ladle;
  wash: clean, lather, rinse; apply: spread, smear, squirt ...).
- Ego4D narrations cover workshops, gardens and homes, so common hand tools are added.

Canonical tool names are what a tuple's `tool` field holds and what the segmenter is prompted
with, so they are short nouns ("knife", "cloth", "rolling pin").
"""

from __future__ import annotations

import re
from dataclasses import dataclass

LEXICON_VERSION = "1"

# canonical name -> synonyms (lowercase; the canonical name is a synonym of itself)
TOOLS: dict[str, tuple[str, ...]] = {
    # cutlery (EPIC: spoon, knife, fork)
    "knife": ("knife", "knives", "cleaver", "blade", "chopper", "mezzaluna", "bread knife", "chef knife",
              "paring knife", "butter knife", "steak knife", "kitchen knife", "putty knife"),
    "spoon": ("spoon", "spoons", "teaspoon", "teaspoons", "tablespoon", "wooden spoon", "scoop", "coffee scoop",
              "stirrer", "measuring spoon", "slotted spoon", "soup spoon", "dessert spoon", "food spade",
              "rice paddle", "serving spoon"),
    "fork": ("fork", "forks"),
    # utensils (EPIC)
    "spatula": ("spatula", "spatulas", "scraper", "turner", "fish slice"),
    "ladle": ("ladle",),
    "whisk": ("whisk", "beater", "egg beater"),
    "peeler": ("peeler", "potato peeler", "potato peelers", "carrot peeler", "peelers", "skinner"),
    "grater": ("grater", "cheese grater", "zester", "cheese grinder"),
    "scissors": ("scissors", "scissor", "kitchen scissors"),
    "tongs": ("tongs", "tong", "wooden device"),
    "rolling pin": ("rolling pin",),
    "masher": ("masher", "potato masher"),
    "chopsticks": ("chopsticks", "chopstick"),
    "pestle": ("pestle",),
    "garlic press": ("garlic press",),
    "can opener": ("can opener", "tin opener", "bottle opener", "opener", "corkscrew"),
    "pizza cutter": ("pizza cutter",),
    "cookie cutter": ("cookie cutter", "pastry cutter", "cutter"),
    "slicer": ("slicer", "mandolin", "mandoline"),
    "lighter": ("lighter",),
    "thermometer": ("thermometer",),
    "skewer": ("skewer", "skewers"),
    # cleaning equipment and material (EPIC: sponge, cloth, brush) + towels and napkins (materials)
    "sponge": ("sponge", "scrubber", "scourer", "scouring pad", "steel wool", "sponges"),
    "cloth": ("cloth", "rag", "dishcloth", "dish cloth", "washing cloth", "cleaning cloth", "wash cloth",
              "washcloth", "dishrag", "cloths", "rags"),
    "towel": ("towel", "tea towel", "dish towel", "hand towel", "dishtowel", "duster", "towels"),
    "paper towel": ("paper towel", "paper towels", "kitchen roll", "kitchen paper", "kitchen towel"),
    "tissue": ("tissue", "tissues", "napkin", "napkins", "serviette", "paper napkin"),
    "brush": ("brush", "pastry brush", "dish brush", "washing up brush", "scrubbing brush", "brusher",
              "paintbrush", "paint brush", "scrub brush", "hairbrush"),
    "toothbrush": ("toothbrush",),
    "broom": ("broom", "sweeping brush"),
    "mop": ("mop",),
    "vacuum cleaner": ("vacuum cleaner", "vacuum", "hoover"),
    # workshop, garden and household hand tools (Ego4D scenarios)
    "hammer": ("hammer", "mallet"),
    "screwdriver": ("screwdriver", "screw driver"),
    "wrench": ("wrench", "spanner"),
    "pliers": ("pliers", "plier"),
    "saw": ("saw", "handsaw", "hacksaw", "hand saw"),
    "drill": ("drill", "power drill", "drill driver"),
    "chisel": ("chisel",),
    "sandpaper": ("sandpaper", "sand paper"),
    "trowel": ("trowel",),
    "shovel": ("shovel", "spade", "garden spade"),
    "rake": ("rake",),
    "hoe": ("hoe",),
    "shears": ("shears", "pruning shears", "secateurs", "hedge trimmer", "clippers", "pruner"),
    "lawn mower": ("lawn mower", "lawnmower", "mower"),
    "iron": ("iron",),
    "soldering iron": ("soldering iron",),
    "needle": ("needle", "sewing needle"),
    "pen": ("pen", "ballpoint"),
    "pencil": ("pencil",),
    "marker": ("marker", "felt tip"),
    "tape measure": ("tape measure", "measuring tape"),
    "ruler": ("ruler",),
    "paint roller": ("paint roller", "roller"),
    "stick": ("stick", "wooden stick"),
    "corer": ("corer", "apple corer"),
    "comb": ("comb",),
    "razor": ("razor",),
}

# Held containers that act as a tool only with a scooping verb ("scoop out oatmeal with cup").
CONTAINERS: dict[str, tuple[str, ...]] = {
    "cup": ("cup", "mug", "measuring cup"),
    "glass": ("glass",),
    "bowl": ("bowl",),
    "jug": ("jug", "pitcher"),
}

HAND_WORDS = frozenset({"hand", "hands", "finger", "fingers", "palm", "palms", "fist", "thumb"})

# Modifiers dropped before looking a phrase up ("the small wooden spoon" -> "spoon").
_MODIFIERS = frozenset({
    "a", "an", "the", "his", "her", "my", "their", "its", "your", "our", "some", "both", "one", "two",
    "this", "that", "another", "other", "same", "new", "old", "small", "big", "large", "little", "long",
    "short", "clean", "dirty", "wet", "dry", "sharp", "blunt", "plastic", "metal", "metallic", "steel",
    "silver", "left", "right", "second", "first", "red", "blue", "green", "black", "white", "yellow",
    "electric", "hand-held", "handheld", "kitchen-", "wood",
})

_SYN_TO_TOOL: dict[str, str] = {s: c for c, syns in TOOLS.items() for s in (c, *syns)}
_SYN_TO_CONTAINER: dict[str, str] = {s: c for c, syns in CONTAINERS.items() for s in (c, *syns)}
_MAX_SYN_WORDS = max(len(s.split()) for s in (*_SYN_TO_TOOL, *_SYN_TO_CONTAINER))

_WORD = re.compile(r"[a-z][a-z'\-]*")


def words(text: str) -> list[str]:
    """Lowercase word tokens (apostrophes and hyphens kept inside words)."""
    return _WORD.findall(text.lower())


def _strip(tokens: list[str]) -> list[str]:
    toks = [t[:-2] if t.endswith("'s") else t for t in tokens]
    return [t for t in toks if t not in _MODIFIERS]


def _lookup(tokens: list[str], table: dict[str, str]) -> str | None:
    """Longest synonym that ends the phrase (English compounds are head-final:
    "bread knife" -> knife), then the longest synonym anywhere in it."""
    toks = _strip(tokens)
    if not toks:
        return None
    for k in range(min(_MAX_SYN_WORDS, len(toks)), 0, -1):
        hit = table.get(" ".join(toks[-k:]))
        if hit is not None:
            return hit
    for k in range(min(_MAX_SYN_WORDS, len(toks)), 0, -1):
        for i in range(len(toks) - k + 1):
            hit = table.get(" ".join(toks[i:i + k]))
            if hit is not None:
                return hit
    return None


def lexicon_tool(phrase: str | list[str]) -> str | None:
    """The canonical tool a noun phrase names, or None when the lexicon does not know it."""
    tokens = words(phrase) if isinstance(phrase, str) else list(phrase)
    return _lookup(tokens, _SYN_TO_TOOL)


def container(phrase: str | list[str]) -> str | None:
    tokens = words(phrase) if isinstance(phrase, str) else list(phrase)
    return _lookup(tokens, _SYN_TO_CONTAINER)


def canonical_tool(phrase: str | None) -> str | None:
    """Canonical name for a tool named by anyone (lexicon, LLM, user): the lexicon's name when
    it knows the phrase, else the phrase itself lowercased without articles or modifiers.
    None for an empty phrase or one that names the hand."""
    if phrase is None:
        return None
    tokens = words(phrase)
    if not tokens:
        return None
    known = _lookup(tokens, _SYN_TO_TOOL) or _lookup(tokens, _SYN_TO_CONTAINER)
    if known is not None:
        return known
    toks = _strip(tokens)
    if not toks or all(t in HAND_WORDS for t in toks):
        return None
    return " ".join(toks)


def is_hand(tokens: list[str]) -> bool:
    toks = _strip(tokens)
    return bool(toks) and toks[-1] in HAND_WORDS


# ----------------------------------------------------------------------------------------------
# Verbs


@dataclass(frozen=True)
class VerbRule:
    """How a verb relates to tools.

    default: the tool the verb implies when nothing else names one (None: the verb is a tool
      action only when a held tool is known, e.g. "wash" with a sponge in hand).
    compatible: tools that can perform the verb (a tool held from the context must be one).
    hand_objects / object_tools: object words that decide it (peel banana -> hand,
      cut paper -> scissors), checked before the default.
    """

    default: str | None
    compatible: frozenset[str]
    hand_objects: frozenset[str] = frozenset()
    object_tools: tuple[tuple[frozenset[str], str], ...] = ()


def _rule(default: str | None, compatible: tuple[str, ...] | set[str], hand_objects: tuple[str, ...] = (),
          object_tools: tuple[tuple[tuple[str, ...], str], ...] = ()) -> VerbRule:
    comp = frozenset(compatible) | ({default} if default else set())
    return VerbRule(default, comp, frozenset(hand_objects),
                    tuple((frozenset(o), t) for o, t in object_tools))


_CUT_TOOLS = ("knife", "scissors", "saw", "shears", "pizza cutter", "cookie cutter", "slicer")
_STIR_TOOLS = ("spoon", "spatula", "fork", "chopsticks", "ladle", "whisk", "stick")
_SCOOP_TOOLS = ("spoon", "ladle", "spatula", "fork", "knife", "cup", "glass", "bowl", "jug", "chopsticks")
_WIPE_TOOLS = ("cloth", "sponge", "towel", "tissue", "paper towel")
_WASH_TOOLS = ("sponge", "brush", "cloth", "toothbrush")
_SCISSOR_OBJECTS = ("paper", "bag", "packet", "package", "packaging", "thread", "string", "fabric", "tape",
                    "ribbon", "wrapper", "label", "hair", "card", "cardboard", "sachet", "film", "wrap", "envelope",
                    "box")
_SAW_OBJECTS = ("plank", "planks", "wood", "timber", "log", "logs", "lumber", "pipe", "beam")
_HAND_PEEL = ("banana", "bananas", "orange", "oranges", "mandarin", "clementine", "satsuma", "egg", "eggs",
              "garlic", "onion", "onions", "packet", "package", "film", "lid", "label", "sticker", "paper",
              "plastic", "wrapper", "foil", "cabbage", "lettuce", "leaves", "leaf", "shell", "shells", "prawn",
              "prawns", "shrimp", "lychee", "tape", "seal", "skin", "corn", "cover")
_PEELER_OBJECTS = ("potato", "potatoes", "carrot", "carrots", "cucumber", "parsnip", "parsnips", "apple", "apples",
                   "courgette", "zucchini", "ginger", "pear", "squash", "butternut", "asparagus", "beetroot",
                   "turnip", "swede", "radish", "aubergine", "eggplant")
_SPREADS = ("butter", "jam", "hummus", "humus", "mayonnaise", "mayo", "nutella", "honey", "margarine", "paste",
            "mustard", "pesto", "spread", "cheese", "marmite", "ketchup", "icing", "frosting")
_BODY = ("hand", "hands", "face", "arm", "arms", "fingers", "finger")

TOOL_VERBS: dict[str, VerbRule] = {
    # cut class
    **{v: _rule("knife", _CUT_TOOLS, object_tools=((_SCISSOR_OBJECTS, "scissors"), (_SAW_OBJECTS, "saw")))
       for v in ("cut", "chop", "slice", "dice", "mince", "halve", "julienne", "carve", "fillet", "quarter",
                 "score", "debone")},
    "trim": _rule("knife", _CUT_TOOLS, object_tools=((("hedge", "hedges", "bush", "bushes", "branch", "branches",
                                                       "plant", "plants", "grass", "tree", "shrub"), "shears"),)),
    "prune": _rule("shears", ("shears", "knife", "saw")),
    "clip": _rule(None, ("shears", "scissors")),
    # peel
    "peel": _rule(None, ("peeler", "knife"), hand_objects=_HAND_PEEL, object_tools=((_PEELER_OBJECTS, "peeler"),)),
    "skin": _rule(None, ("peeler", "knife"), hand_objects=_HAND_PEEL, object_tools=((_PEELER_OBJECTS, "peeler"),)),
    "core": _rule("corer", ("corer", "knife")),
    "scale": _rule(None, ("knife",), object_tools=((("fish",), "knife"),)),
    # mix class
    "stir": _rule("spoon", _STIR_TOOLS),
    "mix": _rule("spoon", _STIR_TOOLS),
    "whisk": _rule("whisk", ("whisk", "fork")),
    "beat": _rule("whisk", ("whisk", "fork")),
    "toss": _rule(None, ("tongs", "spoon", "spatula", "fork", "chopsticks")),
    "fold": _rule(None, ("spatula", "spoon")),
    # scoop class
    "scoop": _rule("spoon", _SCOOP_TOOLS),
    "spoon": _rule("spoon", _SCOOP_TOOLS),
    "ladle": _rule("ladle", ("ladle", "spoon")),
    "serve": _rule(None, ("ladle", "spoon", "spatula", "tongs", "fork")),
    "scrape": _rule("knife", ("knife", "spoon", "spatula", "fork", "scraper")),
    "skim": _rule("spoon", ("spoon", "ladle")),
    # apply class
    "spread": _rule(None, ("knife", "spatula", "spoon", "brush"), object_tools=((_SPREADS, "knife"),)),
    "smear": _rule(None, ("knife", "spatula", "spoon", "brush"), object_tools=((_SPREADS, "knife"),)),
    "apply": _rule(None, ("knife", "spatula", "spoon", "brush"), object_tools=((_SPREADS, "knife"),)),
    "butter": _rule("knife", ("knife",)),
    "coat": _rule(None, ("brush", "spoon")),
    "baste": _rule("brush", ("brush", "spoon")),
    "glaze": _rule("brush", ("brush", "spoon")),
    # wash / clean class
    **{v: _rule(None, _WASH_TOOLS, hand_objects=_BODY) for v in ("wash", "clean", "lather", "soap", "cleanse")},
    "sponge": _rule("sponge", ("sponge",)),
    "wipe": _rule("cloth", _WIPE_TOOLS, object_tools=()),
    "dust": _rule("cloth", ("cloth", "towel", "brush")),
    "polish": _rule("cloth", _WIPE_TOOLS),
    "dry": _rule("towel", ("towel", "cloth", "tissue", "paper towel")),
    "scrub": _rule("sponge", ("sponge", "brush", "cloth", "toothbrush")),
    "scour": _rule("sponge", ("sponge", "brush", "cloth")),
    "brush": _rule("brush", ("brush", "toothbrush", "comb", "broom"),
                   object_tools=((("teeth", "tooth"), "toothbrush"),)),
    "sweep": _rule("broom", ("broom", "brush")),
    "mop": _rule("mop", ("mop",)),
    "vacuum": _rule("vacuum cleaner", ("vacuum cleaner",)),
    "hoover": _rule("vacuum cleaner", ("vacuum cleaner",)),
    # other food work
    "grate": _rule("grater", ("grater",)),
    "zest": _rule("grater", ("grater", "knife", "peeler")),
    "shred": _rule(None, ("grater", "knife", "fork")),
    "mash": _rule("masher", ("masher", "fork", "spoon")),
    "crush": _rule(None, ("pestle", "masher", "knife", "rolling pin", "garlic press")),
    "grind": _rule(None, ("pestle",)),
    "pound": _rule(None, ("pestle", "hammer", "rolling pin")),
    "roll": _rule(None, ("rolling pin",)),
    "flatten": _rule(None, ("rolling pin", "spatula")),
    "stab": _rule("fork", ("fork", "knife", "skewer")),
    "pierce": _rule("fork", ("fork", "knife", "skewer")),
    "prick": _rule("fork", ("fork", "knife", "skewer")),
    "skewer": _rule("skewer", ("skewer", "fork", "knife")),
    "flip": _rule("spatula", ("spatula", "tongs", "fork"), hand_objects=("page", "pages", "book", "switch", "card",
                                                                        "cards", "coin", "mattress")),
    "turn": _rule(None, ("spatula", "tongs", "fork")),
    "eat": _rule(None, ("fork", "spoon", "chopsticks", "knife")),
    "taste": _rule(None, ("spoon", "fork", "chopsticks")),
    "poke": _rule(None, ("fork", "knife", "stick", "chopsticks", "skewer")),
    "dip": _rule(None, ()),  # a held tool dipped into something: the dipped object is the tool
    # workshop and house
    "hammer": _rule("hammer", ("hammer",)),
    "nail": _rule("hammer", ("hammer",)),
    "hit": _rule(None, ("hammer",)),
    "saw": _rule("saw", ("saw",)),
    "drill": _rule("drill", ("drill",)),
    "screw": _rule(None, ("screwdriver", "drill", "wrench")),
    "unscrew": _rule(None, ("screwdriver", "drill", "wrench", "pliers")),
    "tighten": _rule(None, ("screwdriver", "wrench", "pliers", "drill")),
    "loosen": _rule(None, ("screwdriver", "wrench", "pliers", "drill")),
    "unbolt": _rule("wrench", ("wrench", "pliers")),
    "chisel": _rule("chisel", ("chisel",)),
    "sand": _rule("sandpaper", ("sandpaper",)),
    "solder": _rule("soldering iron", ("soldering iron",)),
    "strip": _rule(None, ("pliers", "knife")),
    "dig": _rule("shovel", ("shovel", "trowel", "fork")),
    "rake": _rule("rake", ("rake",)),
    "hoe": _rule("hoe", ("hoe",)),
    "mow": _rule("lawn mower", ("lawn mower",)),
    "iron": _rule("iron", ("iron",)),
    "sew": _rule("needle", ("needle",)),
    "stitch": _rule("needle", ("needle",)),
    "paint": _rule("brush", ("brush", "paint roller")),
    "write": _rule("pen", ("pen", "pencil", "marker")),
    "draw": _rule("pen", ("pen", "pencil", "marker")),
    "mark": _rule(None, ("pen", "pencil", "marker", "knife")),
    "measure": _rule(None, ("tape measure", "ruler")),
    "light": _rule(None, ("lighter",)),
    "comb": _rule("comb", ("comb",)),
    "shave": _rule("razor", ("razor",)),
}

# Verbs whose action the hands perform on the object (EPIC classes take, put, open, close, insert,
# turn-on/off, pour, move, remove, throw, shake, squeeze, empty, fill, ... and their instances).
HAND_VERBS = frozenset({
    "take", "get", "grab", "pick", "collect", "fetch", "retrieve", "put", "place", "lay", "leave", "set",
    "position", "return", "insert", "load", "unload", "pack", "open", "close", "shut", "switch", "press", "push",
    "pull", "lift", "raise", "lower", "tilt", "hold", "carry", "bring", "move", "transfer", "slide", "drop",
    "throw", "discard", "bin", "empty", "pour", "drizzle", "tip", "fill", "refill", "add", "sprinkle", "season",
    "salt", "spray", "squirt", "squeeze", "shake", "swirl", "rinse", "soak", "submerge", "immerse", "drain",
    "strain", "filter", "sieve", "adjust", "check", "inspect", "examine", "look", "watch", "read", "search",
    "find", "wait", "count", "smell", "sniff", "feel", "touch", "tap", "pat", "dab", "wrap", "cover", "uncover",
    "unwrap", "seal", "reseal", "tie", "untie", "unfold", "knead", "form", "shape", "stretch", "tear", "rip",
    "break", "crack", "split", "divide", "separate", "hang", "attach", "connect", "plug", "unplug", "wear",
    "remove", "unpack", "arrange", "sort", "stack", "gather", "choose", "select", "drink", "bite", "lick",
    "chew", "swallow", "walk", "enter", "step", "sit", "stand", "kick", "give", "pass", "receive", "hand",
    "type", "scroll", "click", "water", "wet", "crumple", "scrunch", "rub", "massage", "cook", "fry", "boil",
    "heat", "bake", "toast", "thread", "bend", "twist", "flush", "wring", "unlock", "lock", "rotate", "spin",
    "release", "finish", "start", "stop", "weigh", "steam", "plate", "dispose", "recycle", "rearrange",
    "straighten", "tidy", "unroll", "fix", "assemble", "disassemble", "detach", "clamp", "fasten", "unclip",
    "unzip", "zip", "button", "unbutton", "fit", "stuff", "hug", "dial", "play", "operate", "support", "keep",
    "replace",
})

# Verbs after which the object they take is in the hand (for tools held from the context).
PICKUP_VERBS = frozenset({"take", "get", "grab", "pick", "collect", "fetch", "retrieve", "hold", "lift", "bring",
                          "carry", "use", "remove", "raise"})
# Verbs after which the object they take has left the hand.
PUTDOWN_VERBS = frozenset({"put", "place", "drop", "throw", "leave", "return", "hang", "insert", "set", "lay",
                           "discard", "bin", "release", "replace", "stack", "arrange", "pack", "load"})
# Verbs that are the name of the tool they use ("spoon rice", "brush the tray").
TOOL_NAMING_VERBS: dict[str, str] = {
    "spoon": "spoon", "ladle": "ladle", "whisk": "whisk", "brush": "brush", "hammer": "hammer", "saw": "saw",
    "drill": "drill", "rake": "rake", "mop": "mop", "iron": "iron", "hoe": "hoe", "chisel": "chisel",
    "sponge": "sponge", "shovel": "shovel", "grate": "grater", "mash": "masher", "sweep": "broom", "skewer": "skewer",
}

_IRREGULAR = {
    "took": "take", "taken": "take", "ate": "eat", "eaten": "eat", "swept": "sweep", "dug": "dig", "threw": "throw",
    "thrown": "throw", "brought": "bring", "held": "hold", "got": "get", "gotten": "get", "put": "put", "cut": "cut",
    "set": "set", "shut": "shut", "hit": "hit", "split": "split", "spread": "spread", "left": "leave",
    "broke": "break", "broken": "break", "tore": "tear", "torn": "tear", "shook": "shake", "shaken": "shake",
    "drank": "drink", "bit": "bite", "gave": "give", "given": "give", "sewn": "sew", "ground": "grind",
    "wrung": "wring", "hung": "hang", "laid": "lay", "sat": "sit", "stood": "stand", "found": "find", "dries": "dry",
    "fries": "fry", "tries": "try", "empties": "empty", "carries": "carry", "uses": "use", "using": "use",
}

KNOWN_VERBS = frozenset(TOOL_VERBS) | HAND_VERBS | {"use"}


def verb_lemma(word: str) -> str | None:
    """Base form of a verb token if it is a verb the lexicon knows (stirring -> stir,
    slices -> slice, chopped -> chop, dries -> dry), else None."""
    w = word.lower()
    if w in KNOWN_VERBS:
        return w
    if w in _IRREGULAR:
        return _IRREGULAR[w]
    cands: list[str] = []
    if w.endswith("ing") and len(w) > 4:
        stem = w[:-3]
        cands += [stem, stem + "e"]
        if len(stem) > 2 and stem[-1] == stem[-2]:
            cands.append(stem[:-1])
    if w.endswith("ied"):
        cands.append(w[:-3] + "y")
    if w.endswith("ed") and len(w) > 3:
        stem = w[:-2]
        cands += [stem, w[:-1]]
        if len(stem) > 2 and stem[-1] == stem[-2]:
            cands.append(stem[:-1])
    if w.endswith("ies"):
        cands.append(w[:-3] + "y")
    if w.endswith("es"):
        cands.append(w[:-2])
    if w.endswith("s") and not w.endswith("ss"):
        cands.append(w[:-1])
    for c in cands:
        if c in KNOWN_VERBS:
            return c
    return None
