"""Distributed SLAT (Funiak et al. section 7): one node per camera, robust message passing.

Modules: ``gaussian`` (information-form pieces), ``protocol`` (message schemas, plain JSON),
``transport`` (in-memory and Eclipse Zenoh), ``faults`` (loss, delay, crash, partition),
``spanning_tree`` (who holds which clique, the network junction tree), ``node`` (one camera's
filter), ``runtime`` (node process loop, epoch clock), ``simulate`` (all nodes in one process),
``slat_model`` (the centralised SLAT model as evidence factors). See docs/distributed.md.
"""
