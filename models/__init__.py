"""Retriever (RD-Encoder), text-action policy and planner — built in later issues."""
