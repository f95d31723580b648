"""WiP (Wild-Poser) training: pairwise UWB distances -> full-body pose, for the wip_mocap runtime.

Modules: `skeleton` (joint sets and layouts, mirrored from the Rust core), `data` (windows from the
`wip-mocap dataset build` .npz, augmentation, simulated measurements), `model` (the network), `losses`,
`train` (the training loop, checkpoints, DDP), `export` (ONNX with the contract in its metadata),
`evaluate` (autoregressive evaluation following the project's metric definitions).
"""

CONTRACT_VERSION = 3  # 3: the optional `sigma` output (docs/wip-contract.md)
