"""The planners and their parts. The common interface: `interface`. The paper's three modules, one
file each: the Laplace head `laplace`, the fusion `fusion`, the gate `gate`. The planner they feed:
`planner`; mini SparseDrive and the instrument planner: `model`; its losses and matching: `losses`,
`matching`; the planners that need no perception: `baselines`."""
