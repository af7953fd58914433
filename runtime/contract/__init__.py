"""The contract with modelgen: compiling, caching and loading generated/."""
