"""What robot and controller agree on: messages, FRI 1.x codec, Zenoh keys, robot descriptions."""
