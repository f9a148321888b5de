"""Split one CasADi-generated C file into translation units that gcc compiles in parallel.

gcc spends the time of a CasADi library in its largest functions, and one file is one core:
the MPC's residual Jacobian, generated as a few large functions
(:data:`cadelac.control.arm_ode.RESIDUAL_JACOBIAN_CHUNKS`), compiles in a fraction of the
time when those functions sit in files of their own.

Why this rewrites generated C text (the one place in the project that does): CasADi's
``CodeGenerator`` writes every function a Function calls into the same file, as
``static int casadi_fN(...)``, and has no option to emit them into several files. The
alternative that needs no text edits, generating each large function as a Function of its
own and calling it from the caller's graph as an ``external``, needs those pieces compiled
before the caller's graph can even be built, and changes the generated calls between them.
So the split stays, limited to what CasADi's output fixes: the header line of a
``casadi_fN`` (:data:`_FUNC_RE`) and the linkage keywords of the preamble's global helpers
(:data:`_GLOBAL_DEF_RE`). The code itself, and the flags it is compiled with, are unchanged;
``tests/codegen/test_split.py`` checks that a split library computes what the single unit
does.
"""

from __future__ import annotations

import re

#: The header line CasADi writes for every function a Function calls (CasADi 3.8).
_FUNC_RE = re.compile(
    r"^static int (casadi_f\d+)\(const casadi_real\*\* arg, casadi_real\*\* res, "
    r"casadi_int\* iw, casadi_real\* w, int mem\) \{$",
    re.MULTILINE,
)
#: The preamble's non-static helper definitions (made static in the units that copy it).
_GLOBAL_DEF_RE = re.compile(
    r"^((?:void|int|casadi_real|casadi_int|const char\*|const casadi_int\*) casadi_\w+\()",
    re.MULTILINE,
)
_HIDDEN = '__attribute__((visibility("hidden"))) int '
_SIGNATURE = "(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem)"


def split_functions(text: str, min_share: float = 0.1) -> list[str] | None:
    """Split generated C into translation units that gcc can compile in parallel.

    gcc spends the time of a CasADi library in its largest functions, and one file is one
    core. Every ``casadi_fN`` of at least ``min_share`` of the file moves to a file of its
    own (the shared preamble — macros, constants, helpers — copied in); the last unit keeps
    everything else. All ``casadi_fN`` become hidden globals with prototypes in every unit,
    since a moved function may call others. Same code, same flags; ``None`` when no
    function is large enough to be worth it.
    """
    matches = list(_FUNC_RE.finditer(text))
    if not matches:
        return None
    spans = [(m, text.index("\n}\n", m.end()) + 3) for m in matches]
    big = [(m, end) for m, end in spans if (end - m.start()) >= min_share * len(text)]
    if not big:
        return None
    # The preamble's global helpers (casadi_project, casadi_version, ...) stay defined in
    # the last unit; the others get private copies.
    preamble = _GLOBAL_DEF_RE.sub(r"static \1", text[: matches[0].start()]).replace(
        "CASADI_SYMBOL_EXPORT ", "static "
    )
    closing = '\n#ifdef __cplusplus\n} /* extern "C" */\n#endif\n'
    protos = "".join(_HIDDEN + m.group(1) + _SIGNATURE + ";\n" for m in matches)
    units = [
        preamble + protos + text[m.start() : end].replace("static int ", _HIDDEN, 1) + closing
        for m, end in big
    ]
    moved = {m.start() for m, _ in big}
    rest, last = [text[: matches[0].start()], protos], matches[0].start()
    for m, end in spans:
        rest.append(text[last : m.start()])
        if m.start() not in moved:
            rest.append(text[m.start() : end].replace("static int ", _HIDDEN, 1))
        last = end
    rest.append(text[last:])
    return [*units, "".join(rest)]
