"""Like-for-like line count of tyre_node/**/*.py (issue 17: "the package shrinks").

    python3 tools/line_count.py [NOW_REV] [--other] [-v]     (from the repository root; NOW_REV default main)

It needs the full git history (a shallow clone lacks a58a11e and the feature commits).

Lines = `wc -l` of `git show REV:FILE` for every tyre_node/**/*.py tracked at REV.
- before: a58a11e (before issue 17), each file mapped to the folder its code lives in now (MAP_BEFORE);
  ros/harness.py went to tools/testing/ (out of the product) and is shown on its own row.
- now: NOW_REV, per folder.
- features (issue 15 `tyre fit`, issue 16 the new fusion), conservative:
  * FEATURE_FILES: files that exist only for the feature, every line counted;
  * every other file: only the lines `git blame -w -M -C NOW_REV` attributes to a commit in FEATURE_COMMITS
    (commits that implement the feature, chosen by their message); a feature line that a later
    refactor/shrink commit touched is attributed to that commit and so NOT counted as a feature.
"""
import collections
import subprocess
import sys

BEFORE = "a58a11e"
NOW = sys.argv[1] if len(sys.argv) > 1 else "main"

MAP_BEFORE = {  # a58a11e path (prefix) -> folder now
    "tyre_node/cli/demo": "demo", "tyre_node/ros/demo_sweep.py": "demo",
    "tyre_node/ros/params.py": "core", "tyre_node/ros/models.py": "core",
    "tyre_node/ros/cdr.py": "(top-level)",   # ros/state_msg.py (a 10-line re-export shim, deleted) stays in ros
    "tyre_node/ros/harness.py": "tools/testing (out of the product)",
}
FEATURE_FILES = {
    "15": ["tyre_node/fit/", "tyre_node/cli/fit.py"],
    "16": ["tyre_node/cli/eval.py", "tyre_node/fusion/evaluate.py", "tyre_node/fusion/uncertainty.py",
           "tyre_node/fusion/channels.py", "tyre_node/fusion/refit.py"],
}
FEATURE_COMMITS = {
    "15": ["8ebab52",  # tyre fit (issue 15): staged robust least squares, .tir writer, report
           "30748b8", "b48676b", "bbcd9fe", "bcad018", "d9cad77", "1f975a4",  # tyre fit behaviour
           "be17200",  # tyre fit: the MF's Fx/Fy stages evaluate the forces only (solve(moments=False))
           "65b390d",  # tyre fit/train: a .tir named on the command line may come from its own folder
           "448adb6", "76e634f"],  # make demo: stage 7 'fit' and its report
    "16": ["758e12b",  # references that lack a channel (item 7)
           "771b9ae",  # asymmetric head under a prior, K-member ensemble, calibrated std, force/fused_std (items 1, 6)
           "40cfec3",  # simulator low-speed slip model (item 4)
           "3b3b123",  # generalisation suite, tyre eval (item 5)
           "e8bb454",  # fused_std in the contract, fusion.publish_std, the demo's live fused std
           "7eb25d1", "c29153e",  # unknown road friction (item 3)
           "3903124",  # checkpoint format 2, conformal calibration level
           "d9193fb",  # physics first (refit MF under the network), relaxation-lag features
           "bd874ea",  # shrinkage of the correction towards the refit MF
           "651d41f",  # early-stopping split in 1 s blocks
           "0b66b5a", "be60c6c", "d4b0868",  # refit at the kinematic kappa; refit compared; error by regime
           "3191dff", "3f52084", "80bc819"],  # the non-linear slip relaxation (chord length, low-speed fade,
                                              # first-order hold) and making it the default
}
# Not features of 15/16, shown only with --other (to explain where "now - features" grew): the serving
# loop (node performance), issue 13 (turn slip) and issue 14 (hardening), by the same blame rule
OTHER_COMMITS = ["064d73b", "6ef2184", "d7c6439", "c3a89c8", "040a5e5", "3a2f032"]


def git(*args: str) -> str:
    return subprocess.run(["git", *args], capture_output=True, text=True, check=True).stdout


def py_files(rev: str) -> list[str]:
    return [f for f in git("ls-tree", "-r", "--name-only", rev, "tyre_node").split() if f.endswith(".py")]


def lines(rev: str, path: str) -> int:
    return git("show", f"{rev}:{path}").count("\n")


def folder_now(path: str) -> str:
    parts = path.split("/")[1:-1]
    return "/".join(parts) if parts else "(top-level)"


def folder_before(path: str) -> str:
    for prefix, folder in MAP_BEFORE.items():
        if path.startswith(prefix):
            return folder
    return folder_now(path)


def blamed_commits(rev: str, path: str) -> list[str]:
    out = git("blame", "-w", "-M", "-C", "--line-porcelain", rev, "--", path)
    commits, expect_header = [], True
    for line in out.splitlines():
        if expect_header:
            commits.append(line.split()[0])
            expect_header = False
        elif line.startswith("\t"):
            expect_header = True
    return commits


def main() -> None:
    full = {issue: {git("rev-parse", c).strip() for c in cs} for issue, cs in FEATURE_COMMITS.items()}
    before, now = collections.Counter(), collections.Counter()
    feature = {"15": collections.Counter(), "16": collections.Counter()}
    per_file: list[tuple[str, str, int]] = []
    for f in py_files(BEFORE):
        before[folder_before(f)] += lines(BEFORE, f)
    for f in py_files(NOW):
        folder = folder_now(f)
        now[folder] += lines(NOW, f)
        whole = [i for i, prefixes in FEATURE_FILES.items() if any(f.startswith(p) for p in prefixes)]
        if whole:
            n = lines(NOW, f)
            feature[whole[0]][folder] += n
            per_file.append((whole[0], f + " (whole file)", n))
            continue
        counts = collections.Counter()
        for c in blamed_commits(NOW, f):
            for issue, commits in full.items():
                if c in commits:
                    counts[issue] += 1
        for issue, n in counts.items():
            feature[issue][folder] += n
            per_file.append((issue, f, n))
    folders = sorted(set(before) | set(now), key=lambda k: (k.startswith("tools"), k))
    print(f"| folder | before ({BEFORE}, mapped) | now ({git('rev-parse', '--short', NOW).strip()}) "
          "| of now: issue 15 | of now: issue 16 | now − features | vs before |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    tb = tn = t15 = t16 = 0
    for k in folders:
        b, n, a, c = before[k], now[k], feature["15"][k], feature["16"][k]
        rest = n - a - c
        print(f"| {k} | {b} | {n} | {a} | {c} | {rest} | {rest - b:+d} |")
        if not k.startswith("tools"):
            tb, tn, t15, t16 = tb + b, tn + n, t15 + a, t16 + c
    print(f"| **product total** | **{tb}** | **{tn}** | **{t15}** | **{t16}** | **{tn - t15 - t16}** "
          f"| **{tn - t15 - t16 - tb:+d}** |")
    if "--other" in sys.argv:
        other = {git("rev-parse", c).strip() for c in OTHER_COMMITS}
        extra = collections.Counter()
        for f in py_files(NOW):
            if not any(f.startswith(p) for ps in FEATURE_FILES.values() for p in ps):
                extra[folder_now(f)] += sum(c in other for c in blamed_commits(NOW, f))
        print()
        print("lines now blamed to the serving loop / issue 13 / issue 14 commits (not features of 15/16): "
              + ", ".join(f"{k} {v}" for k, v in sorted(extra.items()) if v) + f"; total {sum(extra.values())}")
    if "-v" in sys.argv:
        print()
        for issue, f, n in sorted(per_file):
            print(f"issue {issue}: {n:5d} {f}")


main()
