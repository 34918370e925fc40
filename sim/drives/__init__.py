"""The simulated CAN drives' host: the plant each drive drives and the threads, buses and
processes that serve them (`host`, `teleop_sim`, `side`, `pair`, `cli`). What a drive answers is
its protocol's (`common.motors.protocols`)."""
