"""Equal CPU time for A/B arms: log each arm's process CPU time (user + system, all threads) every
30 s, and stop an arm (SIGTERM: the trainer checkpoints and exits) once it has used CAP seconds.

    python training/default-weights/cpu_watch.py CAP LOG NAME=PID[:OFFSET] [NAME=PID[:OFFSET] ...]

OFFSET: CPU seconds the arm used before this process (a run resumed in a new process), added to
what is logged and to what CAP counts.

Used for A/B 11 (ab.md): ``cpu_watch.py 7500 runs/ab-v1v2/cpu.log v1=PID v2=PID``. A line of LOG
is ``<unix time> <name> <cpu seconds>``; a checkpoint's CPU time is read off it by its file time.
"""
import os
import signal
import sys
import time

CAP, LOG = float(sys.argv[1]), sys.argv[2]
arms, offsets = {}, {}
for arg in sys.argv[3:]:
    name, _, rest = arg.partition("=")
    pid, _, offset = rest.partition(":")
    arms[name], offsets[name] = pid, float(offset or 0)
tick = os.sysconf("SC_CLK_TCK")
sent = set()
with open(LOG, "a") as log:
    while arms:
        for name, pid in list(arms.items()):
            try:
                with open(f"/proc/{pid}/stat") as fh:
                    fields = fh.read().rsplit(")", 1)[1].split()  # after the command name, which may hold spaces
            except OSError:  # the arm has ended
                del arms[name]
                continue
            cpu = offsets[name] + (int(fields[11]) + int(fields[12])) / tick  # utime, stime (proc(5) fields 14, 15)
            log.write(f"{time.time():.0f} {name} {cpu:.1f}\n")
            log.flush()
            if cpu >= CAP and name not in sent:
                os.kill(int(pid), signal.SIGTERM)
                sent.add(name)
        time.sleep(30)
