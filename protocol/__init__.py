"""protocol — typed messages, key expressions and the msgpack codec (versioned, validated).

messages.py : one frozen record per exchange (Envelope + body), PROTOCOL_VERSION.
keys.py     : the key table under poricov/<swarm>/…, builders, parse_key, key_matches.
codec.py    : encode / decode; every defect is a DecodeError with a short `reason`.
Pure: imports neither zenoh nor anything of agent/ or runtime/.
"""
