"""The recorder's Physics interface on the physics logic in this process (no Zenoh):
:class:`shared.local_physics.LocalPhysics` (the controller's evaluation shares it)."""

from shared.local_physics import LocalPhysics

__all__ = ["LocalPhysics"]
