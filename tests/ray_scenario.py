"""Ray builds as users run them, inside a network namespace of their own (run by test_backends.py).

    unshare -n python tests/ray_scenario.py RAW OUT SCRATCH

Only loopback exists in the namespace (Ray binds some servers to the machine's interface
address even when told 127.0.0.1, and these machines allow loopback traffic only). Builds
RAW twice with the gpdata CLI: on a local Ray (``ray.init()``, ``--jobs 2``) into OUT/local,
and on a cluster started with ``ray start --head`` plus a second node attached with
``ray start --address`` into OUT/cluster. Writes SCRATCH/result.json: the return codes, the
nodes the cluster had, and the listening sockets that were not on loopback (must be none).
"""
from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from clusters import free_port, listening_outside_loopback, start, stop, tool, wait_for


def main(raw: str, out: str, scratch: str) -> None:
    scratch_p = Path(scratch)
    subprocess.run(["ip", "link", "set", "lo", "up"], check=True)
    # a Ray temp folder of our own (short: it holds Unix sockets), so no other Ray on the machine is seen
    ray_tmp = tempfile.mkdtemp(prefix="gpray-", dir="/tmp")
    env = dict(os.environ, HOME=scratch, RAY_TMPDIR=ray_tmp, RAY_USAGE_STATS_ENABLED="0", PYTHONUNBUFFERED="1")
    subprocess.run([tool("ray"), "get-auth-token", "--generate"], env=env, check=True, capture_output=True)
    gpdata = [sys.executable, "-m", "gp_data.cli.main", "build"]
    res: dict = {}
    local = subprocess.run(gpdata + [raw, f"{out}/local", "--backend", "ray", "--jobs", "2", "--quiet"],
                           env=env, check=False, capture_output=True, text=True, timeout=300)
    res["local"] = {"rc": local.returncode, "out": local.stdout[-2000:], "err": local.stderr[-4000:]}

    port = free_port()
    addr = f"127.0.0.1:{port}"
    common = ["--node-ip-address", "127.0.0.1", "--num-cpus", "1", "--disable-usage-stats", "--block"]
    head = start([tool("ray"), "start", "--head", "--port", str(port), "--include-dashboard", "false", *common],
                 scratch_p / "head.log", env=env)
    procs = [head]
    try:
        def gcs_up():
            with socket.socket() as s:
                return s.connect_ex(("127.0.0.1", port)) == 0

        wait_for(gcs_up, 120, "ray head", procs)
        node = start([tool("ray"), "start", "--address", addr, *common], scratch_p / "node.log", env=env)
        procs.append(node)
        check = ("import ray,sys,time; ray.init(address=sys.argv[1], log_to_driver=False)\n"
                 "t=time.time()\n"
                 "while len([n for n in ray.nodes() if n['Alive']])<2 and time.time()-t<120: time.sleep(0.2)\n"
                 "print(len([n for n in ray.nodes() if n['Alive']]))")
        n = subprocess.run([sys.executable, "-c", check, addr], env=env, check=False, capture_output=True, text=True, timeout=180)
        res["nodes"] = int(n.stdout.strip() or 0) if n.returncode == 0 else -1
        build = subprocess.run(gpdata + [raw, f"{out}/cluster", "--backend", "ray", "--scheduler", addr, "--quiet"],
                               env=env, check=False, capture_output=True, text=True, timeout=300)
        res["cluster"] = {"rc": build.returncode, "out": build.stdout[-2000:], "err": build.stderr[-4000:]}
        res["outside_loopback"] = listening_outside_loopback([p.pid for p in procs])
        res["listening_checked"] = True
    finally:
        for p in reversed(procs):
            stop(p, grace=15)
        (scratch_p / "result.json").write_text(json.dumps(res, indent=1))
        shutil.rmtree(ray_tmp, ignore_errors=True)


if __name__ == "__main__":
    main(*sys.argv[1:4])
