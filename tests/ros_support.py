"""What the tests that talk to the nodes over DDS share: where the node commands are, the
environment of a node process on a test's domain, and a test-side node (the probe)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor

from train_advisory.io import resources as bundled

BIN = Path(sys.executable).parent
PARAMS = str(bundled.config_dir() / "nodes.yaml")


def env_for(domain: int) -> dict:
    """A node process's environment: loopback discovery on ``domain``."""
    return {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": str(domain)}


class Probe:
    """A test-side rclpy node on its own context and domain."""

    def __init__(self, domain: int, name: str = "test_probe"):
        self.ctx = rclpy.context.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node(name, context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)

    def spin_until(self, predicate, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.1)
            if predicate():
                return True
        return False

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def start_bridge(port: int, domain: int, *params: str, command=None) -> subprocess.Popen:
    """A bridge process on 127.0.0.1:port (``-p`` params), once it accepts connections."""
    args = [*(command or [str(BIN / "train-advisory-bridge")]), "--ros-args", "-p", f"port:={port}"]
    for p in params:
        args += ["-p", p]
    proc = subprocess.Popen(args, env=env_for(domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            pytest.fail(f"bridge exited {proc.returncode}: {proc.communicate()[0]}")
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return proc
        except OSError:
            time.sleep(0.2)
    proc.kill()
    pytest.fail(f"bridge did not start: {proc.communicate()[0]}")


def start_recorder(out, domain, *params, preexec_fn=None) -> subprocess.Popen:
    """A recorder process writing under ``out`` (``-p`` params)."""
    args = [str(BIN / "train-advisory-recorder"), "--ros-args", "-p", f"output_dir:={out}"]
    for p in params:
        args += ["-p", p]
    return subprocess.Popen(args, env=env_for(domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            preexec_fn=preexec_fn)
