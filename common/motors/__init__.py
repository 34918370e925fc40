"""Motors over CAN: one package per protocol (`protocols`: codec, driver, its part of the
commands, its simulated drive's frames), what drivers share (`driver`, `busload`, `frame`), and
the `teleop can` commands (`cli_*`). Codecs build frames and decode them and do no I/O; drivers
only move frames through python-can.
"""
