# One process on the best available device (CPU fallback): Lightning Fabric's interface
# without importing Lightning for a world of one; any other setting builds a Fabric.
_target_: torchstereo.engine.single.make_fabric  # what launches the ranks
                                                 #   allowed: torchstereo.engine.single.make_fabric
                                                 #     (one process: no Lightning import) |
                                                 #     lightning_fabric.Fabric
accelerator: auto        # device kind
                         #   allowed: auto | cpu | gpu | cuda | mps
devices: 1               # devices (processes) per node; -1: every visible GPU
                         #   unit: devices; allowed: integer ≥ 1 or -1
strategy: auto           # how processes are launched
                         #   allowed: auto | ddp | ddp_spawn
num_nodes: 1             # nodes
                         #   unit: nodes; allowed: integer ≥ 1
precision: 32-true       # Fabric precision plug-in; the moments are float64 whatever it is
                         #   allowed: 32-true
