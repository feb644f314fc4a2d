"""What an instruction says in words: the objects it names (evidence for a task family) and its slots — colours in
order of mention, and which side (left/right) goes with which arm, bin, drawer or cube.

    w = read_words("open the drawer with the left hand, then put the blue cube inside")
    w.evidence          # {"drawer", "cube", "hand_arm"}
    w.colors            # ["blue"]
    w.arm_mentions      # [ArmMention(side="left", role="with", clause=0)]
    w.clauses[0]        # the words of "open the drawer with the left hand"

MiniLM (``text_match.py``) decides which family a paraphrase means among the families these words allow; its cosine
alone cannot (shared/NOTES.md: "open the drawer" vs "close the drawer" 0.91, "red cube" vs "blue cube" 0.83). The
slots are read here, by words, never by cosine.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

COLORS = ("red", "blue", "green", "yellow")
SIDES = ("left", "right")
_WORD = re.compile(r"[a-z]+")

# object words → evidence name (synonyms a user types for the objects of our scenes)
OBJECT_WORDS = {
    "cube": "cube", "cubes": "cube",
    "block": "block", "blocks": "block", "brick": "block",
    "bar": "bar", "rod": "bar", "beam": "bar", "stick": "bar", "pole": "bar", "plank": "bar",
    "bin": "bin", "bins": "bin", "basket": "bin", "baskets": "bin", "container": "bin", "containers": "bin",
    "drawer": "drawer", "drawers": "drawer",
}
ARM_NOUNS = {"gripper", "grippers", "arm", "arms", "hand", "hands"}
HANDOVER_VERBS = {"pass", "passes", "transfer", "transfers", "give", "gives", "handover", "handoff", "swap"}
HAND_NOT_VERB = {"two", "both", "left", "right", "other", "one", "each", "my", "the", "a", "its", "either"}
BOTH_WORDS = {"both", "two"}
SORT_WORDS = {"sort", "sorts", "sorting", "organise", "organize", "match", "matching"}
# motions none of our task families does: a family never matches an instruction that asks for one (a library
# episode still may: a teleoperated task can do anything)
UNSUPPORTED_VERBS = {"throw", "toss", "eat", "cook", "break", "smash", "paint", "kick", "cut", "wash", "push",
                     "stack", "spin", "shake", "squeeze", "drink", "fold", "pour", "roll", "draw", "write"}
TO_WORDS = {"to", "into", "towards", "toward", "over"}
FROM_WORDS = {"from", "with", "using", "by", "via"}
CLAUSE_BREAKS = {"and", "then", "after", "afterwards", "next", "finally", "first"}


@dataclass(frozen=True)
class ArmMention:
    """"the left gripper" and how it is used. role: "to" (a receiver: "to the left hand"), "from" (the doer or
    giver: "with/from/using the left arm") or "" (no preposition). clause: the index in ``Words.clauses``."""

    side: str
    role: str
    clause: int


@dataclass
class Words:
    tokens: list[str]
    clauses: list[list[str]]
    evidence: set[str] = field(default_factory=set)
    colors: list[str] = field(default_factory=list)  # in order of first mention
    arm_mentions: list[ArmMention] = field(default_factory=list)
    bin_sides: list[tuple[str, int]] = field(default_factory=list)  # ("left", clause) for "the left bin"
    unsupported: list[str] = field(default_factory=list)

    def clause_has(self, clause: int, evidence: str) -> bool:
        return any(OBJECT_WORDS.get(t) == evidence for t in self.clauses[clause])

    def clause_colors(self, clause: int) -> list[str]:
        return [t for t in self.clauses[clause] if t in COLORS]


def _split_clauses(text: str) -> list[list[str]]:
    """Clauses at commas, semicolons and "and"/"then"/...: each names one step."""
    out: list[list[str]] = [[]]
    for piece in re.split(r"[,;.]", text.lower()):
        if out[-1]:
            out.append([])
        for t in _WORD.findall(piece):
            if t in CLAUSE_BREAKS:
                if out[-1]:
                    out.append([])
                continue
            out[-1].append(t)
    return [c for c in out if c] or [[]]


def read_words(text: str) -> Words:
    clauses = _split_clauses(text)
    toks = [t for c in clauses for t in c]
    w = Words(tokens=toks, clauses=clauses)
    for t in toks:
        if t in OBJECT_WORDS:
            w.evidence.add(OBJECT_WORDS[t])
        if t in COLORS and t not in w.colors:
            w.colors.append(t)
        if t in UNSUPPORTED_VERBS:
            w.unsupported.append(t)
        if t in SORT_WORDS:
            w.evidence.add("sort")
        if t in HANDOVER_VERBS:
            w.evidence.add("handover")
    for ci, clause in enumerate(clauses):
        for i, t in enumerate(clause):
            prev = clause[i - 1] if i else ""
            if t in ("hand", "hands") and i == 0:
                w.evidence.add("handover")  # "hand the block ..." (a verb at the clause start)
            elif t == "hand" and prev not in HAND_NOT_VERB and i + 1 < len(clause) and clause[i + 1] in (
                    "the", "it", "over", "off"):
                w.evidence.add("handover")
            if t in BOTH_WORDS and i + 1 < len(clause) and clause[i + 1] in ARM_NOUNS:
                w.evidence.add("both")
            if t == "other" and i + 1 < len(clause) and clause[i + 1] in ARM_NOUNS:
                w.evidence.add("handover")
            if t not in SIDES:
                continue
            nxt = clause[i + 1] if i + 1 < len(clause) else ""
            role = next((("to" if p in TO_WORDS else "from") for p in reversed(clause[max(0, i - 3):i])
                         if p in TO_WORDS or p in FROM_WORDS), "")
            placed = nxt in ("", "side", "hand") and "on" in clause[max(0, i - 3):i]  # "the bin on the left"
            if placed and w.clause_has(ci, "bin"):
                w.bin_sides.append((t, ci))
            elif placed:
                w.arm_mentions.append(ArmMention(t, "", ci))  # "the cube on the left": that side's arm takes it
            elif nxt in ARM_NOUNS or (nxt == "" and role):
                w.arm_mentions.append(ArmMention(t, role, ci))
            elif OBJECT_WORDS.get(nxt) == "bin":
                w.bin_sides.append((t, ci))
    sides = [m.side for m in w.arm_mentions if m.role == "from"], [m.side for m in w.arm_mentions if m.role == "to"]
    if sides[0] and sides[1] and sides[0][0] != sides[1][0]:
        w.evidence.add("handover")  # "from the left gripper to the right gripper"
    return w


def other(side: str) -> str:
    return "right" if side == "left" else "left"


__all__ = ["ArmMention", "COLORS", "SIDES", "UNSUPPORTED_VERBS", "Words", "other", "read_words"]
