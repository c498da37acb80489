"""Shipped learned rollout policies (Sec. V-D), found by name by `policy.load_policy`.

Each is ONE file written by `policy.export_policy` (``pushsort train export``);
`policy.SHIPPED_POLICIES` maps names to files here (``"learned"``: ``learned.msgpack``).
pyproject.toml declares ``*.msgpack`` here as package data, so a wheel built with the file
in place ships it. ``learned.msgpack`` is the paper's ResNet-18 policy (256 px images, 10
actions) in float16, the best validation epoch of a run on results/policy_data; the file
records which run and epoch it is (training/README.md, "Where training stands").
"""

SHIPPED_POLICIES = {"learned": "learned.msgpack"}
"""Shipped name -> file of this package. Here, not in `policy`, so that the CLI's parser
reads it without importing flax."""
