"""rdverify's JSON-lines protocol in its plainest form (no numpy). WRONG ON PURPOSE: it answers
every attack with the rewards unchanged and every defense with the uniform policy, so rdverify
reports violations: `rdverify verify --impl-cmd "python examples/minimal_protocol.py"`."""
import json
import sys

for line in sys.stdin:
    request = json.loads(line)
    rewards = request["mdp"]["rewards"]
    if request["op"] == "attack":
        answer = {"rewards": rewards}  # R̂ = R̄: right only if π† is already ε-robust
    elif request["op"] == "defend":
        n_actions = len(rewards[0])
        answer = {"policy": [[1.0 / n_actions] * n_actions for _ in rewards]}  # not P3's optimum
    else:
        answer = {"error": f"unknown op {request['op']!r}"}
    print(json.dumps(answer), flush=True)
