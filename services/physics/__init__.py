"""Physics service: the MuJoCo Shadow hand turning a bottle cap, over Zenoh.

``sim`` holds the logic (no zenoh import), ``__main__`` the thin transport.
See docs/physics.md.
"""
