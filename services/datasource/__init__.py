"""Datasource service: demonstrations recorded through the simulated hand.

``demonstrator`` (scripted teleoperator) and ``glove`` (data-glove log replay)
produce joint targets; ``recorder`` drives the physics service in lockstep
with them and keeps the physics-corrected postures; ``cli`` is
``manifolds record``; ``__main__`` the Zenoh service. See docs/datasource.md.
"""
