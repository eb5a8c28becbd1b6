#!/usr/bin/env python3
"""The house's measures (issue 40): lines per crate, long functions, string errors in library
APIs, unsafe blocks. Reads the source tree only; prints a Markdown table.

    deploy/house.py            every measure
    deploy/house.py --check    also fails (exit 1) when a crate holds over 20 % of the code
"""
import pathlib
import re
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
# a function's signature through its opening brace (a `where` clause and a multi-line
# argument list included)
FN = re.compile(r"^\s*(pub(\([^)]*\))?\s+)?(const\s+)?(async\s+)?(unsafe\s+)?fn\s+(\w+)")
STRING_ERR = re.compile(r"->\s*(Option<)?Result<[^{;]*,\s*String\s*,?\s*>\s*(where|\{)", re.S)
# clap value parsers and FromStr take and give strings by design
PARSER = re.compile(r"fn\s+(parse\w*|from_str|\w+_s|\w+_cm|rate|seconds\w*|positive\w*|every_s|soak_minutes|finite_in)\b")


def crates():
    """(name, directory) of every member of the workspace with a Cargo.toml."""
    out = []
    for toml in sorted(ROOT.glob("**/Cargo.toml")):
        rel = toml.parent.relative_to(ROOT)
        if rel.parts and rel.parts[0] in ("target", ".git"):
            continue
        text = toml.read_text()
        m = re.search(r'^name\s*=\s*"([^"]+)"', text, re.M)
        if m and "[package]" in text:
            out.append((m.group(1), toml.parent))
    return out


def rust_files(d, nested):
    """The .rs files of crate directory `d`, not those of crates nested in it."""
    for f in sorted(d.rglob("*.rs")):
        if any(f.is_relative_to(n) for n in nested):
            continue
        if "target" in f.relative_to(ROOT).parts:
            continue
        yield f


def functions(lines):
    """(name, first line, length) of each function with a body, by brace depth."""
    out = []
    i = 0
    while i < len(lines):
        m = FN.match(lines[i])
        if not m:
            i += 1
            continue
        # find the body's opening brace, or a `;` outside brackets before it (a declaration
        # without a body; a `;` in an array type such as [f64; 4] is inside brackets)
        j, depth, nest, opened, ended = i, 0, 0, False, False
        while j < len(lines) and not ended:
            code = re.sub(r'"([^"\\]|\\.)*"|\'(\\.|[^\\\'])\'|//.*$', "", lines[j])
            for ch in code:
                if ch in "([":
                    nest += 1
                elif ch in ")]":
                    nest -= 1
                elif ch == "{":
                    depth += 1
                    opened = True
                elif ch == "}":
                    depth -= 1
                    if opened and depth == 0:
                        ended = True
                        break
                elif ch == ";" and not opened and nest == 0:
                    ended = True
                    break
            if not ended:
                j += 1
        if opened:
            out.append((m.group(6), i + 1, j - i + 1))
        i += 1
    return out


def main():
    check = "--check" in sys.argv[1:]
    members = crates()
    dirs = [d for _, d in members]
    rows = []
    long80, long150, string_errs, unsafes = [], [], [], 0
    for name, d in members:
        nested = [o for o in dirs if o != d and o.is_relative_to(d)]
        n = 0
        is_lib = (d / "src" / "lib.rs").exists()
        for f in rust_files(d, nested):
            text = f.read_text()
            lines = text.splitlines()
            n += len(lines)
            unsafes += len(re.findall(r"\bunsafe\s*\{", text))
            rel = f.relative_to(ROOT)
            for fname, at, length in functions(lines):
                if length > 80:
                    long80.append((length, f"{rel}:{at} {fname}"))
                if length > 150:
                    long150.append((length, f"{rel}:{at} {fname}"))
            if is_lib and "tests" not in rel.parts and f.name != "main.rs":
                for m in STRING_ERR.finditer(text):
                    head = text.rfind("fn ", 0, m.start())
                    line_start = text.rfind("\n", 0, head) + 1
                    sig = text[line_start : m.end()]
                    public = re.match(r"\s*pub\s", sig) is not None
                    if public and not PARSER.search(sig):
                        line = text.count("\n", 0, head) + 1
                        string_errs.append(f"{rel}:{line}")
        rows.append((name, n))
    total = sum(n for _, n in rows)
    print("| crate | lines | share |\n|---|---|---|")
    worst = 0.0
    for name, n in sorted(rows, key=lambda r: -r[1]):
        share = n / total if total else 0.0
        worst = max(worst, share)
        print(f"| {name} | {n} | {share:.1%} |")
    print(f"\n- **Lines of Rust:** {total} in {len(rows)} crates; the largest crate holds {worst:.1%}.")
    print(f"- **Functions over 80 lines:** {len(long80)}; over 150 lines: {len(long150)}.")
    for length, where in sorted(long150, reverse=True):
        print(f"  - {where} ({length} lines)")
    print(f"- **Public library functions returning `Result<_, String>`** (clap value parsers and `FromStr` aside): {len(string_errs)}.")
    for where in string_errs:
        print(f"  - {where}")
    print(f"- **`unsafe` blocks:** {unsafes}.")
    if check and worst > 0.20:
        print(f"house.py: a crate holds {worst:.1%} of the code, over 20 %", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
