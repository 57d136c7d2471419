"""Controller service: grasp an unknown cap, infer its radius by projection, turn it."""
