"""Test tooling, kept out of the product: the node harness (child-process node, DDS client, load
generator) used by the tests, the benchmarks and the fuzz and soak drivers in `tools/`.

Not on the product's import path: `test/conftest.py`, `bench/` and the `tools/` scripts put
`tools/` on `sys.path` and import `testing.harness`. The product (`tyre_node`) never imports it
(`test/test_layers.py` checks).
"""
