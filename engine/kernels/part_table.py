"""The block's rare parts, called through a table of their addresses instead of linked in.

numba links every compiled callee into its caller and optimises the whole module
again, so on a cold start process_chunk re-optimised its four rare parts and
engine_process everything below it (3.3 s and 3.1 s of a 14 s serial compile on the
development VM). A caller that reaches a part through ``by_address`` holds only a
load from ``TABLE`` and an indirect call in numba's own calling convention: it
compiles without its parts (nothing waits for them) and nothing is optimised twice.
The parts are the rare paths (an event, a control tick, a slip transition, the
limiter above its knee) and the per-chunk call, so the indirect call costs nothing
audible; the arithmetic is the same code either way.

``TABLE`` is this process's: numba's cache keeps code, not addresses, so the
compiled callers name the table by a symbol (``SYMBOL``), and ``fill`` writes the
addresses of the parts compiled for an engine's argument types, before the engine
runs. A part has one slot per lanes precision (``slot``): a float64 and a float32
engine may share a process. The native core (plugins, the engine library) defines
the same symbol in its object, holding the addresses of the parts it links.
"""

import inspect

import llvmlite.binding as ll
import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.core.errors import TypingError
from numba.extending import intrinsic

# One table per copy of the package (the checkout's ``engine`` and the installed
# ``undertone.engine`` could both be imported): each copy's kernels are cached
# under their own package name (_flags.SALT), so each names its own table.
SYMBOL = "undertone_part_table." + __name__.rsplit(".", 1)[0]
# The parts called by address, by name (their slot order).
NAMES = ("process_chunk", "apply_event", "silence_voice", "transition_lanes",
         "exponential_lanes", "output_lanes", "retune")
PRECISIONS = ("float64", "float32")          # the lanes' dtype picks a part's variant
N_SLOTS = len(NAMES) * len(PRECISIONS)

TABLE = np.zeros(N_SLOTS, dtype=np.int64)
ll.add_symbol(SYMBOL, TABLE.ctypes.data)

# name -> (dispatcher, declared result type, position of its ``lanes`` argument)
PARTS = {}
# slot -> the argument types this process's callers compiled a call with, and the
# types of the part whose address the slot holds. A caller typed against a slot with
# other types is a typing error, a part filled against a caller of other types a
# RuntimeError: the table holds one address per slot.
CALLED = {}
FILLED = {}


def slot(name: str, precision: str) -> int:
    """The table slot of part ``name`` for lanes of ``precision``."""
    return NAMES.index(name) * len(PRECISIONS) + PRECISIONS.index(precision)


def by_address(dispatcher, returns=types.none):
    """A function kernels call instead of ``dispatcher``: the same arguments, through
    the table. ``returns`` is the part's result type, declared because typing the
    call must not compile the part; ``fill`` checks it against the compiled part."""
    name = dispatcher.py_func.__name__
    lanes_at = list(inspect.signature(dispatcher.py_func).parameters).index("lanes")
    PARTS[name] = (dispatcher, returns, lanes_at)

    @intrinsic
    def call(typingctx, *args):
        argtys = tuple(args[0].types) if len(args) == 1 and isinstance(
            args[0], types.StarArgTuple) else tuple(args)
        k = slot(name, str(argtys[lanes_at].dtype))
        plain = tuple(types.unliteral(t) for t in argtys)
        other = _conflict(k, plain)
        if other is not None:
            raise TypingError(f"{name} is called by address with two signatures: "
                              f"{other} and {plain}")
        CALLED[k] = plain
        sig = returns(types.StarArgTuple.from_types(argtys))

        def codegen(context, builder, sig, llargs):
            fnty = context.call_conv.get_function_type(returns, list(plain))
            values = [context.cast(builder, v, t, u) for v, t, u in zip(
                cgutils.unpack_tuple(builder, llargs[0]), argtys, plain)]
            addr = builder.load(cgutils.gep(builder, table_global(builder.module), 0, k))
            result = cgutils.alloca_once_value(builder, context.get_constant_null(returns))
            # An empty slot (a table nobody filled: a bug) skips the part rather than
            # jumping to address 0 on the audio thread.
            with builder.if_then(cgutils.is_not_null(builder, addr), likely=True):
                status, res = context.call_conv.call_function(
                    builder, builder.inttoptr(addr, fnty.as_pointer()), returns,
                    list(plain), values)
                with cgutils.if_unlikely(builder, status.is_error):
                    context.call_conv.return_status_propagate(builder, status)
                builder.store(res, result)
            return builder.load(result)

        return sig, codegen

    call.__name__ = call.__qualname__ = f"{name}_by_address"
    return call


def table_global(module):
    """The table's declaration in an LLVM module (its definition is elsewhere)."""
    try:
        return module.get_global(SYMBOL)
    except KeyError:
        return ir.GlobalVariable(module, ir.ArrayType(ir.IntType(64), N_SLOTS), SYMBOL)


def _conflict(k: int, argtypes: tuple):
    """Other argument types than ``argtypes`` that slot ``k`` is bound to in this
    process (by the part it holds or the callers typed against it), or None."""
    for bound in (FILLED.get(k, argtypes), CALLED.get(k, argtypes)):
        if bound != argtypes:
            return bound
    return None


def compiled(name: str, argtypes: tuple):
    """Part ``name`` compiled (or loaded from numba's cache) for ``argtypes``: its
    compile result, checked against the declared result and the callers' types."""
    dispatcher, returns, lanes_at = PARTS[name]
    k = slot(name, str(argtypes[lanes_at].dtype))
    other = _conflict(k, argtypes)
    if other is not None:
        raise RuntimeError(f"{name}: its slot and callers are bound to {other}, the "
                           f"engine's arrays give {argtypes}")
    dispatcher.compile(argtypes)
    cres = dispatcher.overloads[argtypes]
    if cres.signature.return_type != returns:
        raise RuntimeError(f"{name} returns {cres.signature.return_type}, its callers "
                           f"expect {returns}")
    return k, cres


def fill(part_types, entry_types: tuple) -> None:
    """Write the address of each part, compiled for ``part_types(part, entry_types)``
    (its argument types when engine_process has ``entry_types``), into the table."""
    for name, (dispatcher, _returns, _at) in PARTS.items():
        argtypes = part_types(dispatcher, entry_types)
        k, cres = compiled(name, argtypes)
        TABLE[k] = cres.library.get_pointer_to_function(cres.fndesc.llvm_func_name)
        FILLED[k] = argtypes


def linked_parts(entry, part_types) -> dict:
    """For an object that links the parts itself (the native core): slot -> compile
    result of each part, for every signature ``entry`` (engine_process) was compiled
    with in this process; ``part_types(part, entry_types)`` gives a part's types."""
    found = {}
    for entry_types in entry.signatures:
        for name, (dispatcher, _returns, _at) in PARTS.items():
            k, cres = compiled(name, part_types(dispatcher, entry_types))
            found[k] = cres
    return found


def define_table(context, module, parts: dict) -> None:
    """The table's definition in ``module``, holding the address of each part in
    ``parts`` (slot -> compile result; the module links their libraries) and 0 in
    the other slots."""
    i64 = ir.IntType(64)
    values = [ir.Constant(i64, 0)] * N_SLOTS
    for k, cres in parts.items():
        values[k] = context.declare_function(module, cres.fndesc).ptrtoint(i64)
    table = table_global(module)
    table.initializer = ir.Constant(table.value_type, values)
