"""Motors over CAN: pure codecs (`mit`, `odrive`), drivers (`driver`) and the `teleop can` commands.

Codecs build frames and decode them and do no I/O; drivers only move frames through python-can.
"""
