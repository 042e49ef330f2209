"""The agent machine's phases, one module each (gen_statem's shape: a phase owns its data)."""
