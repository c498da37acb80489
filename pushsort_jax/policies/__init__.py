"""Shipped learned rollout policies (Sec. V-D), found by name by `policy.load_policy`.

Each is ONE file written by `policy.export_policy` (``pushsort train export``);
`policy.SHIPPED_POLICIES` maps names to files here (``"learned"``: ``learned.msgpack``).
pyproject.toml declares ``*.msgpack`` here as package data, so a wheel built with the file
in place ships it. This version holds none: the paper-scale training run needs a GPU host.
"""

SHIPPED_POLICIES = {"learned": "learned.msgpack"}
"""Shipped name -> file of this package. Here, not in `policy`, so that the CLI's parser
reads it without importing flax."""
