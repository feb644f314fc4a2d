"""RD-Encoder retriever."""
