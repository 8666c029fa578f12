"""The core's adapters to the outside: the only modules of `seod` that import a viewer or transport
library (import-linter's core contract names them). Nothing in the core imports them; the command-line
tools wire them in."""
