"""Applications: the command line and the stack supervisor."""
