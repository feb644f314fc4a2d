"""The planner: ``instruction.plan_instruction`` (global instruction → ordered subtask instructions) and the visual
completion detector that tells the runtime when the current subtask is done (from images + proprio only)."""
