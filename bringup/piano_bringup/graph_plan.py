"""The plan of a node-graph run: the nodes it starts, their kinds, and each node's ROS parameters,
built from the run's RunConfig (the run options' node parameters are declared in
piano_training.options); and GraphError, what a graph run that fails raises.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from piano_contract import names
from piano_training.options import RunConfig, node_parameters
from piano_training.tables import load_intermediate_tables, load_tables

from .launcher import NodeSpec

DEFAULT_STEP_PERIOD = 0.01  # seconds of sim time per observation


class GraphError(RuntimeError):
    """The graph run failed; str() is one line (naming the node when one is to blame)."""


# -- the nodes of a run and their parameters -------------------------------------------------------

@dataclass(frozen=True)
class NodeKind:
    package: str
    executable: str
    module: str
    cls: str


SIM = NodeKind("piano_sim", "sim_node", "piano_sim.sim_node", "SimNode")
CORNER = NodeKind("learning_agents", "corner_node", "learning_agents.corner_node", "CornerNode")
TRAINING = NodeKind("training_agent", "training_node", "training_agent.training_node", "TrainingNode")
INTERMEDIATE = NodeKind("intermediate_agent", "intermediate_node", "intermediate_agent.intermediate_node",
                        "IntermediateNode")
VIZ = NodeKind("piano_sim", "viz_node", "piano_sim.viz_node", "VizNode")


@dataclass
class GraphPlan:
    """What one run starts: the node specs, the parameters every node takes, the files nodes save."""

    nodes: list[NodeSpec]
    kinds: dict[str, NodeKind]
    common: dict[str, Any]
    corner_tables: list[Path]
    training_tables: Path
    intermediate_tables: Path
    init_meta: dict[str, Any] | None = None


def plan_graph(scenario, config: RunConfig, work: Path, *, init: str | Path | None = None,
               init_parts: str = "all", step_period: float = DEFAULT_STEP_PERIOD) -> GraphPlan:
    """The seven nodes with the run's parameters (the same RunConfig `piano train` uses)."""
    nodes_dir = work / "nodes"
    nodes_dir.mkdir(parents=True, exist_ok=True)
    corner_out = [nodes_dir / f"corner{i}_q.npy" for i in range(4)]
    training_out = nodes_dir / "training_tables.npz"
    intermediate_out = nodes_dir / "intermediate_tables.npz"
    for path in [*corner_out, training_out, intermediate_out]:
        path.unlink(missing_ok=True)  # only what this run saves is gathered
    corner_in = [""] * 4
    training_in = intermediate_in = ""
    init_meta = None
    if init:
        q_tables, training, init_meta = load_tables(init)
        for i, q in enumerate(q_tables):
            corner_in[i] = str(nodes_dir / f"init_corner{i}_q.npy")
            np.save(corner_in[i], q)
        if init_parts == "all":
            training_in = str(nodes_dir / "init_training_tables.npz")
            np.savez(training_in, **training)
            intermediate = load_intermediate_tables(init)
            if intermediate:
                intermediate_in = str(nodes_dir / "init_intermediate_tables.npz")
                np.savez(intermediate_in, **intermediate)
    _check_supported(config)
    scenario_path = str(scenario.path)
    options = node_parameters(config)  # the run options each node takes (piano_training.options)
    # the lengths are among the options' node parameters: the scenario's effective ones (piano_sim.lengths)
    # unless the command line gave them, as `piano train` runs them
    sim = {"scenario": scenario_path, **options["sim"], "step_period": float(step_period)}
    learner = options["corner"]
    training = {**options["training"], "tables_in": training_in, "tables_out": str(training_out)}
    intermediate = {**options["intermediate"], "scenario": scenario_path,
                    "tables_in": intermediate_in, "tables_out": str(intermediate_out)}
    nodes = [NodeSpec(names.SIM_NODE, SIM.package, SIM.executable, sim)]
    kinds = {names.SIM_NODE: SIM}
    for i in range(4):
        name = names.corner_node(i)
        params = {"corner": i, **learner, "tables_in": corner_in[i], "tables_out": str(corner_out[i])}
        nodes.append(NodeSpec(name, CORNER.package, CORNER.executable, params))
        kinds[name] = CORNER
    nodes.append(NodeSpec(names.TRAINING_NODE, TRAINING.package, TRAINING.executable, training))
    kinds[names.TRAINING_NODE] = TRAINING
    nodes.append(NodeSpec(names.INTERMEDIATE_NODE, INTERMEDIATE.package, INTERMEDIATE.executable,
                          intermediate))
    kinds[names.INTERMEDIATE_NODE] = INTERMEDIATE
    for spec in nodes[1:]:
        spec.parameters["use_sim_time"] = True  # the simulator owns time; everyone else follows /clock
    return GraphPlan(nodes, kinds, {}, corner_out, training_out, intermediate_out, init_meta)


def _check_supported(config: RunConfig) -> None:
    """The nodes take the run's options as parameters; a RunConfig they cannot express is refused."""
    from dataclasses import replace

    from intermediate_agent.params import IntermediateParams
    from learning_agents.params import LearnerParams
    from training_agent.params import TrainingParams

    penalty = -1.0 / config.max_steps
    literal = not config.training.blocked_target_update
    i = config.intermediate
    expressible = {
        "learner": LearnerParams(penalty=penalty, sensor_range=config.learner.sensor_range),
        "training": replace(TrainingParams(blocked_penalty=penalty, cell_size=config.training.cell_size),
                            blocked_target_update=not literal),
        "intermediate": replace(IntermediateParams(heading_cell=i.heading_cell),
                                deadlock_rule=i.deadlock_rule),
    }
    for name, value in expressible.items():
        if getattr(config, name) != value:
            raise GraphError(f"the node graph cannot run this configuration: {name} parameters "
                             f"{getattr(config, name)} are not node parameters (docs/interfaces.md)")
