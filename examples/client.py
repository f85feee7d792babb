"""A small client for the pinpose service, for the cell controller (HTTP and TCP).

    python examples/client.py http --url http://127.0.0.1:8080 --cloud scan.ply --pin-range 25:45 \
        [--token T] [--robot-pose X,Y,Z,RX,RY,RZ]
    python examples/client.py tcp --host 127.0.0.1 --port 5020 [--robot-pose X,Y,Z,RX,RY,RZ] [--camera]

Only the standard library plus httpx (for HTTP) is needed.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import sys
from pathlib import Path

CONTENT_TYPES = {".ply": "application/x-ply", ".pcd": "application/x-pcd", ".npy": "application/x-npy"}


def locate_http(url: str, cloud: Path | None, token: str | None = None, robot_pose: str | None = None,
                **options) -> dict:
    """POST a cloud (or nothing: the server's --watch folder) to /v1/locate; returns the JSON answer."""
    import httpx

    headers = {"Authorization": f"Bearer {token}"} if token else {}
    params = {k: v for k, v in options.items() if v is not None}
    if robot_pose:
        params["robot_pose"] = robot_pose
    body = b""
    if cloud is not None:
        body = cloud.read_bytes()
        headers["Content-Type"] = CONTENT_TYPES.get(cloud.suffix.lower(), "application/octet-stream")
    r = httpx.post(url.rstrip("/") + "/v1/locate", content=body, params=params, headers=headers, timeout=60)
    answer = r.json()
    if r.status_code != 200:
        raise RuntimeError(f"HTTP {r.status_code}: [{answer.get('code')}] {answer.get('message')}")
    return answer


class RobotLink:
    """The robot's side of the ASCII TCP interface (docs/robot-interface.md)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 5020, timeout_s: float = 60.0):
        self.sock = socket.create_connection((host, port), timeout=timeout_s)
        self.f = self.sock.makefile("rwb")

    def ask(self, command: str) -> list[str]:
        self.f.write((command + "\n").encode("ascii"))
        self.f.flush()
        line = self.f.readline()
        if not line:
            raise ConnectionError("the server closed the connection")
        return line.decode("ascii").strip().split(",")

    def locate(self, robot_pose: str | None = None, camera: bool = False) -> list[tuple[float, ...]]:
        """Pins as (x, y, z, rx, ry, rz, conf); raises on a non-zero status."""
        cmd = "LOCATE_CAM" if camera else ("LOCATE," + robot_pose if robot_pose else "LOCATE")
        f = self.ask(cmd)
        status, count = int(f[0]), int(f[1])
        if status != 0:
            raise RuntimeError(f"pinpose status {status}: {f[2] if len(f) > 2 else ''}")
        vals = [float(v) for v in f[2:]]
        return [tuple(vals[7 * i: 7 * i + 7]) for i in range(count)]

    def close(self) -> None:
        try:
            self.ask("QUIT")
        except (OSError, ConnectionError):
            pass
        self.f.close()
        self.sock.close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="mode", required=True)
    h = sub.add_parser("http")
    h.add_argument("--url", default="http://127.0.0.1:8080")
    h.add_argument("--cloud", type=Path, help="PLY/PCD/NPY; omit to use the server's --watch folder")
    h.add_argument("--token", default=os.environ.get("PINPOSE_TOKEN"))
    h.add_argument("--pin-range", help="A:B mm")
    h.add_argument("--robot-pose", help="X,Y,Z,RX,RY,RZ (eye-in-hand)")
    t = sub.add_parser("tcp")
    t.add_argument("--host", default="127.0.0.1")
    t.add_argument("--port", type=int, default=5020)
    t.add_argument("--robot-pose", help="X,Y,Z,RX,RY,RZ (eye-in-hand)")
    t.add_argument("--camera", action="store_true", help="camera frame (LOCATE_CAM)")
    args = ap.parse_args(argv)
    try:
        if args.mode == "http":
            ans = locate_http(args.url, args.cloud, args.token, args.robot_pose, pin_range_mm=args.pin_range)
            for pin in ans["pins"]:
                where = pin["base"]["pose_mm_deg"] if pin.get("base") else pin["center_mm"] + list(pin["euler_deg"].values())
                print(f"pin {pin['id']} ({'base' if pin.get('base') else 'camera'}): " + ", ".join(f"{v:.3f}" for v in where))
            print(json.dumps(ans["timing_ms"]))
        else:
            link = RobotLink(args.host, args.port)
            try:
                for i, p in enumerate(link.locate(args.robot_pose, args.camera)):
                    print(f"pin {i}: x,y,z,rx,ry,rz = " + ", ".join(f"{v:.3f}" for v in p[:6]) + f"  conf {p[6]:.2f}")
            finally:
                link.close()
    except (RuntimeError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
