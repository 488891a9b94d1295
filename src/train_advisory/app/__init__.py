"""Applications: the command line, the stack supervisor and the synthetic measured runs' generator."""
