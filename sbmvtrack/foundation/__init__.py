"""The foundation every layer imports and that imports none of them: errors, config, paths, file
writing, the thread policy, worker lifetime, preflight checks, timing and output identity."""
