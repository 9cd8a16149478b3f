"""The reach-ca command line: one module per subcommand."""
