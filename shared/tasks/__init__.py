"""The manipulation tasks the system knows, each defined in one module."""
