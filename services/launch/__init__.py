"""The stack launcher: `lasernav up` starts router + services as supervised processes."""
