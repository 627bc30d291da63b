"""The BarrettHand BH8-262: serial protocol, blocking client, non-blocking driver thread, simulated hand on a pty."""
