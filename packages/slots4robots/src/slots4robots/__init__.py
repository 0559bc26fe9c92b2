"""slots4robots: what joins the three packages.

``push_env`` (the BlockPush envs and their oracle), ``slot_repr`` (object-centric encoders)
and ``ibc_policy`` (Implicit Behavioral Cloning) stay independent of each other; this package
may read all three. :mod:`slots4robots.inputs` says what each representation a policy reads
is, and builds it the same way from a demonstration dataset (training) and from an env
(evaluation).
"""
