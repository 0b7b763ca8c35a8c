"""The type stubs python/isoneedle/_isoneedle.pyi against the compiled module they describe.

Run by ctest (python.stubs) as `/usr/bin/python3 -m unittest test_stubs` with PYTHONPATH pointing at
the built package. The stub next to the imported extension is parsed with `ast` and compared with
the module: the same public names (classes, functions, constants), each class with the same public
members, each member a property, static method or method on both sides, the same parameter names in
the same order (from pybind11's signature line), the same constructor presence and the same
exception bases. A name added to python/bindings.cpp without its stub fails here; so does a stub
for something the module lacks. py.typed must be beside it (PEP 561).
"""
import ast
import inspect
import os
import unittest

import isoneedle
import isoneedle._isoneedle as extension

STUB = os.path.join(os.path.dirname(extension.__file__), "_isoneedle.pyi")
# Dunder methods that are part of the API (others, e.g. __repr__ and pickling, are every class's).
API_DUNDERS = {"__enter__", "__exit__", "__eq__"}


def decorators(node):
    return {d.id if isinstance(d, ast.Name) else getattr(d, "attr", "") for d in node.decorator_list}


def stub_parameters(node):
    """The parameter names of a stub function, less self, `*args` and `**kwargs`, '/' after the
    positional-only ones."""
    args = node.args
    names = [a.arg for a in args.posonlyargs]
    if names:
        names.append("/")
    names += [a.arg for a in args.args]
    if args.kwonlyargs:
        names.append("*")
        names += [a.arg for a in args.kwonlyargs]
    return [n for n in names if n != "self"]


def split_top_level(text):
    parts, depth, current = [], 0, ""
    for c in text:
        if c in "[(":
            depth += 1
        elif c in "])":
            depth -= 1
        if c == "," and depth == 0:
            parts.append(current.strip())
            current = ""
        else:
            current += c
    if current.strip():
        parts.append(current.strip())
    return parts


def runtime_parameters(function, name):
    """The parameter names from pybind11's signature line `name(a: T, b: U = x, /, **kwargs) -> R`."""
    doc = (function.__doc__ or "").lstrip()
    line = doc.split("\n", 1)[0]
    if not line.startswith(name + "("):
        return None  # no signature line (e.g. a slot wrapper)
    inside, depth = "", 0
    for c in line[len(name) + 1:]:
        if c == "(":
            depth += 1
        elif c == ")":
            if depth == 0:
                break
            depth -= 1
        inside += c
    names = []
    for part in split_top_level(inside):
        if part.startswith("**") or (part.startswith("*") and part != "*"):
            continue
        names.append(part.split(":")[0].split("=")[0].strip())
    return [n for n in names if n != "self"]


class StubTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        with open(STUB) as f:
            cls.tree = ast.parse(f.read(), STUB)
        cls.names = {}
        for node in cls.tree.body:
            if isinstance(node, (ast.ClassDef, ast.FunctionDef)):
                cls.names.setdefault(node.name, node)
            elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
                cls.names[node.target.id] = node
            elif isinstance(node, ast.Assign):
                for target in node.targets:
                    if isinstance(target, ast.Name):
                        cls.names[target.id] = node

    def test_stub_and_marker_are_shipped_with_the_module(self):
        self.assertTrue(os.path.isfile(STUB), STUB)
        self.assertTrue(os.path.isfile(os.path.join(os.path.dirname(STUB), "py.typed")))

    def test_module_names(self):
        runtime = {n for n in dir(extension) if not n.startswith("_")}
        stub = {n for n in self.names if not n.startswith("_")}
        self.assertFalse(runtime - stub, "exported by the module but missing from _isoneedle.pyi")
        self.assertFalse(stub - runtime, "in _isoneedle.pyi but not exported by the module")
        self.assertIn("__version__", self.names)
        # The package re-exports all of them.
        self.assertEqual(set(isoneedle.__all__), runtime)

    def test_classes_and_their_members(self):
        checked = 0
        for name, node in sorted(self.names.items()):
            runtime = getattr(extension, name, None)
            if not isinstance(node, ast.ClassDef) or not isinstance(runtime, type):
                continue
            with self.subTest(cls=name):
                stub_bases = [b.id if isinstance(b, ast.Name) else ast.unparse(b) for b in node.bases]
                if issubclass(runtime, BaseException):
                    self.assertEqual(stub_bases, [b.__name__ for b in runtime.__bases__])
                    continue
                members = {}
                for item in node.body:
                    if isinstance(item, ast.FunctionDef):
                        members.setdefault(item.name, item)
                    elif isinstance(item, ast.AnnAssign) and isinstance(item.target, ast.Name):
                        members[item.target.id] = item
                own = {n for n in dir(runtime) if not n.startswith("_")} | (API_DUNDERS & set(vars(runtime)))
                stub = {n for n in members if not n.startswith("_")} | (API_DUNDERS & set(members))
                self.assertFalse(own - stub, f"{name}: members missing from the stub")
                self.assertFalse(stub - own, f"{name}: stub members the class lacks")
                # A class without py::init keeps the slot wrapper (calling it raises "No constructor defined").
                constructible = "__init__" in vars(runtime) and not isinstance(vars(runtime)["__init__"], type(object.__init__))
                self.assertEqual(constructible, "__init__" in members, f"{name}: constructor")
                for member in sorted(stub | ({"__init__"} if constructible else set())):
                    attribute = inspect.getattr_static(runtime, member)
                    item = members[member]
                    if isinstance(attribute, property):
                        self.assertIn("property", decorators(item), f"{name}.{member} is a property")
                        continue
                    self.assertNotIn("property", decorators(item), f"{name}.{member} is no property")
                    self.assertEqual(isinstance(attribute, staticmethod), "staticmethod" in decorators(item),
                                     f"{name}.{member}: static or not")
                    function = attribute.__func__ if isinstance(attribute, staticmethod) else getattr(runtime, member)
                    expected = runtime_parameters(function, member)
                    if expected is not None and member != "__eq__":  # an operator: its parameter's name is pybind11's arg0
                        self.assertEqual(stub_parameters(item), expected, f"{name}.{member}: parameters")
                checked += 1
        self.assertGreaterEqual(checked, 20)  # the 17 result classes, Scenario, InsertionSimulation, ControlLoop

    def test_function_parameters(self):
        for name, node in sorted(self.names.items()):
            # A stub function the module lacks fails test_module_names.
            if isinstance(node, ast.FunctionDef) and not name.startswith("_") and hasattr(extension, name):
                with self.subTest(function=name):
                    self.assertEqual(stub_parameters(node), runtime_parameters(getattr(extension, name), name))


if __name__ == "__main__":
    unittest.main()
