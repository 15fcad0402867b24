"""Where the device's instructions go: the bench firmware's executed
instructions under QEMU, by function.

By hand, never in CI (the log QEMU writes is about 3 GB):

    cargo xtask bench                      # builds the bench firmware
    python3 scripts/target_profile.py      # the 25 busiest functions
    python3 scripts/target_profile.py line_step   # that function's busiest blocks, disassembled

QEMU logs every translation block it translates (`-d in_asm`: its
instructions) and, with chaining off, every one it executes (`-d exec,nochain`:
its address and the function it starts in). A block's executions times its
instructions, summed by function, is that function's share of what ran:
the whole bench (warm-up and setup included), where `cargo xtask bench`
counts the frames alone, so the shares matter here, not the totals.
Functions the compiler inlined count in their caller.
"""
import collections
import os
import re
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ELF = os.path.join(ROOT, "firmware/target/thumbv7em-none-eabihf/release/bench")
LOG = os.environ.get("STPRIM_QEMU_LOG", "/tmp/stprim-qemu-profile.log")


def run_qemu():
    if not os.path.exists(ELF):
        sys.exit(f"{ELF}: missing; `cargo xtask bench` builds it")
    subprocess.run(
        ["qemu-system-arm", "-machine", "mps2-an386", "-cpu", "cortex-m4",
         "-nographic", "-semihosting-config", "enable=on,target=native",
         "-icount", "shift=10", "-kernel", ELF,
         "-d", "in_asm,exec,nochain", "-D", LOG],
        check=True, stdout=subprocess.DEVNULL)


def short(name):
    """A Rust symbol (legacy mangling) as its last two path components."""
    if not name.startswith("_ZN"):
        return name
    parts, rest = [], name[3:]
    while rest and rest[0].isdigit():
        digits = re.match(r"\d+", rest).group()
        size = int(digits)
        parts.append(rest[len(digits):len(digits) + size])
        rest = rest[len(digits) + size:]
    parts = [p for p in parts if not re.fullmatch(r"h[0-9a-f]{16}", p)]
    parts = [re.sub(r"\$LT\$.*\$GT\$", "", p).replace("_$u20$", " ") for p in parts]
    parts = [p for p in parts if p != "_"]
    return "::".join(parts[-2:])


def profile(focus):
    lengths, code = {}, {}
    by_function, by_block = collections.Counter(), collections.Counter()
    block = None
    with open(LOG, "rb") as log:
        for line in log:
            if line.startswith(b"Trace"):
                pc = line[line.index(b"[") + 1:].split(b"/")[1].decode()
                name = line[line.index(b"]") + 2:].strip().decode(errors="replace")
                n = lengths.get(pc, 0)
                by_function[short(name)] += n
                if focus and focus in name:
                    by_block[pc] += n
            elif line.startswith(b"IN:"):
                block = None
            elif line.startswith(b"0x"):
                if block is None:
                    block = "%08x" % int(line[2:10], 16)
                    code[block] = []
                code[block].append(line.decode().rstrip())
                lengths[block] = len(code[block])
    total = sum(by_function.values())
    if not focus:
        print(f"{total} instructions executed")
        for name, n in by_function.most_common(25):
            print(f"{n:12d} {100 * n / total:5.1f} %  {name}")
        return
    inside = sum(by_block.values())
    for pc, n in by_block.most_common(4):
        print(f"== block {pc}: {n} instructions, {100 * n / max(inside, 1):.1f} % of {focus}")
        print("\n".join(code[pc][:48]))


if __name__ == "__main__":
    focus = sys.argv[1] if len(sys.argv) > 1 else None
    if not os.path.exists(LOG) or os.path.getmtime(LOG) < os.path.getmtime(ELF):
        run_qemu()
    profile(focus)
