"""The networks behind ONNX: the contract, sessions, graphs, and images turned into inputs.

- :mod:`.contract`: the ONNX contract (``ModelSpec``: the metadata, inputs and outputs);
- :mod:`.onnx_models`: loading models (``load_models``) and running their sessions;
- :mod:`.onnx_graph`: reading and annotating foreign graphs;
- :mod:`.preprocessing`: images resized and normalized as a model declares, and its outputs decoded.

May import: :mod:`vkfpos_filter._kernels` (the decoding kernel), :mod:`vkfpos_filter.data`,
:mod:`vkfpos_filter.lie` and the root's helpers.
"""
