"""Reads Ocellus's NatNet or VRPN output with a real third-party client and prints what
it got as JSON lines (tests/outputs.rs compares them with the tracks topic).

  outputs_client.py optitrack HOST COMMAND_PORT SECONDS   libmotioncapture's NatNet client
  outputs_client.py vrpn HOST:PORT SECONDS                libmotioncapture's VRPN client
  outputs_client.py natnet HOST COMMAND_PORT SECONDS      the `natnet` package (PyPI)

libmotioncapture (pip `motioncapture`) is the C++ library behind crazyswarm2's
motion_capture_tracking; its Python binding gives rigid bodies by name (position,
rotation). `natnet` is an independent pure-Python NatNet 2.x–4.2 client that exposes the
model definitions, frame numbers, rigid bodies, labeled markers and stamps.
"""
import json
import sys
import time


def emit(obj):
    sys.stdout.write(json.dumps(obj) + "\n")


def libmotioncapture(kind, cfg, seconds):
    import motioncapture

    mc = motioncapture.connect(kind, cfg)
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        mc.waitForNextFrame()
        t = time.monotonic() - t0
        for name, rb in mc.rigidBodies.items():
            q = rb.rotation
            emit({"t": t, "name": name, "position": [float(v) for v in rb.position],
                  "rotation_wxyz": [q.w, q.x, q.y, q.z]})


def natnet_py(host, port, seconds):
    import natnet

    got = {"desc": None, "frames": []}
    c = natnet.NatNetClient(server_ip_address=host, local_ip_address=host,
                            use_multicast=False, command_port=port)
    c.on_data_description_received_event.handlers.append(lambda d: got.__setitem__("desc", d))
    c.on_data_frame_received_event.handlers.append(lambda f: got["frames"].append(f))
    with c:
        info = c.server_info
        emit({"server": info.application_name, "protocol": str(c.protocol_version)})
        c.request_modeldef()
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            c.update_sync()
            time.sleep(0.0005)
    d = got["desc"]
    if d is None:
        raise SystemExit("no model definitions arrived")
    emit({"marker_sets": [[m.name, list(m.marker_names)] for m in d.marker_sets],
          "rigid_bodies": [[rb.name, rb.id_num, [list(m.pos) for m in rb.markers]]
                           for rb in d.rigid_bodies]})
    for f in got["frames"]:
        emit({"frame": f.prefix.frame_number,
              "bodies": [[r.id_num, list(r.pos), list(r.rot), bool(r.tracking_valid), r.marker_error]
                         for r in f.rigid_bodies],
              "markers": [[m.id_num, m.model_id, m.marker_id, bool(m.unlabeled), list(m.pos)]
                          for m in f.labeled_markers],
              "legacy": len(f.unlabeled_marker_pos),
              "mid_exposure": f.suffix.stamp_camera_mid_exposure,
              "received": f.suffix.stamp_data_received,
              "transmit": f.suffix.stamp_transmit})


def main():
    kind = sys.argv[1]
    if kind == "optitrack":
        libmotioncapture("optitrack", {"hostname": sys.argv[2], "port_command": sys.argv[3]},
                         float(sys.argv[4]))
    elif kind == "vrpn":
        libmotioncapture("vrpn", {"hostname": sys.argv[2]}, float(sys.argv[3]))
    elif kind == "natnet":
        natnet_py(sys.argv[2], int(sys.argv[3]), float(sys.argv[4]))
    else:
        raise SystemExit(f"unknown client {kind!r}")


if __name__ == "__main__":
    main()
