"""A trivial bus participant that checks the wiring end to end (``python -m services.probe``)."""
