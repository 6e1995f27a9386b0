"""The HIL harness: scenario + device under test + bus + budgets -> verdict and report."""
