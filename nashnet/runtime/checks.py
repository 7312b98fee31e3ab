"""Defence in depth for the launcher: checks that catch a participant (or an outsider on an
``--insecure`` run) speaking for someone else, whatever the transport let through.

Pure functions over what the launcher collected; it calls them and adds their lines to the
run's problems."""
from __future__ import annotations

from collections import Counter


class Reports:
    """The first report per role wins; any other is counted and named, never used (a forged
    report published after the real one must not change the run's answer)."""

    def __init__(self):
        self.first: dict[str, dict] = {}
        self.extra: Counter[str] = Counter()

    def add(self, role: str, data: dict) -> bool:
        """Keep ``data`` if it is ``role``'s first report; True if it was kept."""
        if role in self.first:
            self.extra[role] += 1
            return False
        self.first[role] = data
        return True

    def problems(self) -> list[str]:
        return [f"{role}: {n} more report(s) after the first, ignored: someone else spoke for {role}"
                for role, n in sorted(self.extra.items())]


def jam_notice_problems(edges: list[dict], detection: str, jammer: bool) -> list[str]:
    """With carrier detection every drop is announced to the receiver by exactly one notice:
    notices counted by the receiver must equal the jammer's drops on that edge. More notices
    than drops are forged (and were used in the computation); fewer, lost."""
    if detection != "carrier" or not jammer:
        return []
    out = []
    for e in edges:
        dropped, notices = e.get("dropped"), e.get("jam_notices")
        if dropped is not None and notices is not None and notices != dropped:
            i, j = e["edge"]
            out.append(f"edge [{i}, {j}]: player {i} counted {notices} jam notices but the jammer dropped "
                       f"{dropped}: {'forged notices were used' if notices > dropped else 'notices were lost'}")
    return out


def rejected_by(reports: dict) -> dict[str, dict]:
    """Per role, the messages it refused by reason (malformed, or a key naming another sender
    than the body): a forger is named even when the run still adds up."""
    out = {}
    for role, rep in sorted(reports.items()):
        rej = rep.get("rejected") if isinstance(rep, dict) else None
        if isinstance(rej, dict) and rej.get("total"):
            out[role] = dict(rej.get("reasons", {}))
    return out


START_GRACE_S = 5.0  # the launcher repeats its start every second while no step is seen


async def matching_start(starts: list, digest: str, rejected, grace: float = START_GRACE_S):
    """The first start in ``starts`` (appended to as they arrive) that names ``digest``, waiting
    up to ``grace`` seconds; every start naming another digest is counted as ``wrong_digest``."""
    import asyncio
    import time

    seen, end = 0, time.monotonic() + grace
    while True:
        for s in starts[seen:]:
            if s.data.get("scenario") in (digest, None):
                return s
            rejected.add("wrong_digest")
        seen = len(starts)
        if time.monotonic() >= end:
            return None
        await asyncio.sleep(0.05)


LATE_TICKS_FRACTION = 0.01  # more than this share of a player's ticks began a period late


def realtime_rate(reports: dict, steps: int, rate_hz: float) -> list[str]:
    """A realtime run on a machine that could not keep its rate is not a run at that rate:
    its neighbours' data was staler than the rate implies. One line naming the worst player
    (empty if the rate was kept); the launcher fails the run with it if it did not converge."""
    late = {r: rep.get("ticks_late") or 0 for r, rep in reports.items()
            if r.startswith("player/") and isinstance(rep, dict) and rep.get("mode") == "realtime"}
    bad = {r: n for r, n in late.items() if n > max(1, LATE_TICKS_FRACTION * steps)}
    if not bad:
        return []
    worst = max(bad, key=bad.get)
    age = reports[worst].get("data_age_ms") or {}
    age_s = f", data age up to {age['max']:.0f} ms" if "max" in age else ""
    return [f"realtime: could not keep {rate_hz:g} Hz: {worst} began {bad[worst]} of {steps} ticks more than "
            f"a period late{age_s} ({len(bad)} player(s) fell behind): this is not the result of a "
            f"{rate_hz:g} Hz run; lower rate_hz or the load"]


# What a participant refused that no genuine participant ever sends: the reason names the key
# it came on ("conflict:out/2"). Threshold zero, for every mode: a genuine sender puts each of its
# steps once, in order, within the window, and Zenoh delivers one publisher's puts once and in
# order, so a single one is proof that someone else put on that key (docs/security-failures.md).
# A byte-for-byte copy ("duplicate") changes nothing and is only counted; so is a malformed
# message (never used).
SEEN = {
    "conflict": "messages for a step already taken, with other contents (two senders on one key; "
                "which one was genuine cannot be told)",
    "stale_duplicate": "copies of a step too old to compare with the one taken (cannot be told apart)",
    "out_of_order": "steps ahead of the sender's next one (a genuine sender never skips a step)",
    "too_far_ahead": "steps further ahead than any genuine sender can be (the window)",
    "beyond_run": "steps beyond the run's last",
    "flag_not_neighbour": "flags for a channel that does not exist (the flagger does not receive from the flagged)",
    "sender_mismatch": "bundles naming a sender that is not an in-neighbour",
}


def key_owner(key: str) -> str:
    """The role whose key ``key`` (relative to the run's prefix) is: the only one allowed to put on it."""
    parts = key.split("/")
    if parts[0] == "out" and len(parts) == 2:
        return f"player/{parts[1]}"
    if parts[0] == "flag" and len(parts) == 3:
        return f"player/{parts[1]}"
    if parts[0] in ("in", "jam"):
        return "jammer"
    if parts[0] in ("report", "status") and len(parts) >= 2:
        return "/".join(parts[1:])
    return "launcher" if parts[0] == "ctl" else "?"


def security_problems(reports: dict, insecure: bool) -> list[str]:
    """One line per key on which something was refused that only a second sender explains: what
    was seen, by whom, how often, and who spoke. Any one fails the run."""
    seen: dict[str, dict[str, Counter]] = {}  # key -> reason -> observer -> count
    for role, rep in sorted(reports.items()):
        rej = rep.get("rejected") if isinstance(rep, dict) else None
        reasons = rej.get("reasons") if isinstance(rej, dict) else None
        if not isinstance(reasons, dict):
            continue
        for r, n in reasons.items():
            base, _, key = str(r).partition(":")
            if "/" in key and type(n) is int and n > 0:
                seen.setdefault(key, {}).setdefault(base, Counter())[role] += n
    out = []
    for key in sorted(seen):
        owner = key_owner(key)
        who = (f"someone other than {owner} (an --insecure run: anyone who reaches its network)" if insecure else
               f"whoever holds {owner}'s certificate besides (or instead of) the genuine {owner}, which "
               f"never sends this (the certificate was stolen, or {owner}'s process was started twice)")
        what = "; ".join(f"{', '.join(f'{obs} refused {n}' for obs, n in sorted(c.items()))} "
                         f"{SEEN.get(base, base)}" for base, c in sorted(seen[key].items()))
        out.append(f"security: on {key}, {owner}'s key, {who} spoke: {what}. The run's answer cannot be "
                   f"trusted (docs/security-failures.md)")
    return out
