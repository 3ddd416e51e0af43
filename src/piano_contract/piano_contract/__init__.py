"""The piano mover's interface contract: topic names, QoS profiles, message encodings."""
