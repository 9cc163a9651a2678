#!/usr/bin/env python3
"""Emulated hand and FSR board on pseudo-terminals, for bringing the driver up without hardware.

    source scripts/env.sh
    python scripts/emulate_hardware.py [--dir /tmp/tic_emulated_hw] [--force 1.0 1.5 0.8]

Starts the Openbionics Artichoke firmware and the FSR board sketch of
tic_hand_driver.emulators (the emulators the driver's tests and the fault campaign use:
banners, hand-shake replies, the firmware's merged reads and persisted toggles, the board's
``t_ms,a0,a1,a2*CS`` lines at 200 Hz) behind two stable paths, DIR/ttyHAND and DIR/ttyFSR, the way
udev's /dev/serial/by-id names a real board. It prints the hand_driver command for those paths and
runs until Ctrl-C or SIGTERM, then removes them. The emulated sensors carry constant fingertip forces
(--force, newtons, thumb / index / middle) converted to ADC counts by the typical FSR 406 curve, or by
--fsr-calibration's file, so hand_driver's `tactile` must show those forces back.

docs/hardware.md, "Bring-up, step by step", step 4 uses it. Exit 0 on Ctrl-C / SIGTERM; 2 with a message
when a path cannot be created.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dir", type=Path, default=Path("/tmp/tic_emulated_hw"),
                        help="folder of the two device paths ttyHAND and ttyFSR (created)")
    parser.add_argument("--force", type=float, nargs=3, default=(1.0, 1.5, 0.8), metavar=("THUMB", "INDEX", "MIDDLE"),
                        help="[N] constant fingertip force on each emulated FSR, 0-20 N")
    parser.add_argument("--fsr-calibration", type=Path, default=None,
                        help="FSR calibration YAML the emulated sensors follow (default: the typical FSR 406 curve)")
    parser.add_argument("--noise-counts", type=float, default=0.0, help="ADC noise of the emulated board [counts]")
    parser.add_argument("--demo-moves", action="store_true",
                        help="the firmware's demo cycle moves the fingers until the driver leaves demo mode "
                             "(an out-of-the-box hand); by default they rest mid-travel")
    args = parser.parse_args(argv)
    if not all(0.0 <= f <= 20.0 for f in args.force):
        parser.error(f"--force: each of {list(args.force)} must be 0-20 N (an FSR 406 saturates near 20 N)")
    from tic_hand_driver import emulators as em

    calibration = None
    if args.fsr_calibration is not None:
        from tic_common.files import FileFormatError
        from tic_hand_driver.fsr_calibration import FsrCalibration

        try:
            calibration = FsrCalibration.from_yaml(str(args.fsr_calibration))
        except (FileFormatError, OSError, ValueError) as exc:
            print(f"emulate_hardware: {exc}", file=sys.stderr)
            return 2
    try:
        args.dir.mkdir(parents=True, exist_ok=True)
        hand_path, fsr_path = args.dir / "ttyHAND", args.dir / "ttyFSR"
        firmware = em.ArtichokeEmulator(hand_path, demo_moves=args.demo_moves).start()
        board = em.FsrBoardEmulator(fsr_path, calibration=calibration, noise_counts=args.noise_counts).start()
    except OSError as exc:
        print(f"emulate_hardware: cannot create the device paths in {args.dir}: {exc}; give a writable --dir",
              file=sys.stderr)
        return 2
    board.force[:] = args.force
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print(f"emulated Artichoke firmware at {hand_path}, FSR board at {fsr_path} "
          f"(forces {list(args.force)} N); run the driver with", flush=True)
    print(f"  ./tic run tic_hand_driver hand_driver --ros-args --params-file "
          f"src/tic_hand_driver/config/hand_driver.yaml -p hand_port:={hand_path} -p fsr_port:={fsr_path}",
          flush=True)
    print("Ctrl-C stops the emulators.", flush=True)
    try:
        while not stop.wait(0.5):
            pass
    finally:
        board.stop()
        firmware.stop()
        for path in (hand_path, fsr_path):
            if path.is_symlink():
                path.unlink()
    print(f"emulators stopped ({firmware.boots} firmware boots, {board.sent} FSR lines sent)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
