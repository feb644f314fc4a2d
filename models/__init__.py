"""What the workbench learns, and the data formats it learns in: ``text_actions`` (the text-action codec) and
``normalization`` (min–max bounds) are numpy-only leaves any layer may import; the retriever (RD-Encoder), the
text-action policy and the planner come in later issues."""
