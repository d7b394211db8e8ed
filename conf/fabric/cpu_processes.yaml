# Several CPU processes (gloo), spawned from this one; set devices to the process count.
_target_: lightning_fabric.Fabric
accelerator: cpu
devices: 2
strategy: ddp_spawn
num_nodes: 1
precision: 32-true
