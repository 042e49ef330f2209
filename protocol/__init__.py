"""protocol — typed messages, key expressions and the msgpack codec (versioned, validated)."""
