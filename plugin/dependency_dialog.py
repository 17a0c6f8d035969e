"""The dialog that offers to install missing Python packages, only on consent.

It shows what is missing, where it would go (the plugin-local folder), the
exact pip command, and runs it in a QProcess when the user clicks Install,
with pip's output as progress. Packages that pip must not install (Debian's
GDAL-linked rasterio and friends) are named with the system command instead.
"""
import importlib

from qgis.PyQt.QtCore import QProcess
from qgis.PyQt.QtWidgets import (QDialog, QDialogButtonBox, QLabel, QPlainTextEdit, QProgressBar,
                                 QPushButton, QVBoxLayout)

from . import dependencies

SYSTEM_HINT = ("These come with QGIS's own Python stack and must be installed by your system's package "
               "manager (Debian/Ubuntu: <code>apt install python3-rasterio python3-scipy python3-skimage</code>; "
               "Windows: the OSGeo4W installer), never with pip: pip builds link a different GDAL.")


def missing_packages(provider):
    """pip names of the packages the provider's algorithms need and cannot import."""
    missing = []
    for alg in provider.algorithms():
        missing += [p for p in alg.missing_dependencies() if p not in missing]
    return missing


class DependencyDialog(QDialog):
    """``python``: the interpreter pip runs under (None: look for one matching QGIS's Python; "": none)."""

    def __init__(self, packages, parent=None, python=None, plugin_root=dependencies.PLUGIN_ROOT):
        super().__init__(parent)
        self.setWindowTitle("Street2GIS — Python packages")
        self.setMinimumWidth(640)
        self.plan = dependencies.install_plan(packages, plugin_root)
        self.plugin_root = plugin_root
        self.python = python if python is not None else dependencies.find_python()
        self.process = None
        self.succeeded = False

        layout = QVBoxLayout(self)
        self.summary = QLabel(self._summary_html())
        self.summary.setWordWrap(True)
        layout.addWidget(self.summary)
        self.progress = QProgressBar()
        self.progress.setRange(0, 1)
        self.progress.setValue(0)
        layout.addWidget(self.progress)
        self.status = QLabel("Nothing is installed until you click Install.")
        self.status.setWordWrap(True)
        layout.addWidget(self.status)
        self.log = QPlainTextEdit()
        self.log.setReadOnly(True)
        self.log.setMinimumHeight(160)
        layout.addWidget(self.log)
        buttons = QDialogButtonBox(QDialogButtonBox.Close)
        self.install_button = QPushButton("Install")
        self.install_button.setEnabled(bool(self.plan.pip_requirements and self.python))
        buttons.addButton(self.install_button, QDialogButtonBox.ActionRole)
        buttons.rejected.connect(self.reject)
        self.install_button.clicked.connect(self.install)
        layout.addWidget(buttons)

    def command(self):
        return [self.python or "python3"] + dependencies.pip_arguments(self.plan)

    def _summary_html(self):
        parts = []
        if self.plan.pip_requirements:
            parts.append("Street2GIS needs these Python packages, which QGIS's Python cannot import: "
                         f"<b>{', '.join(self.plan.pip_requirements)}</b>.<br>Install them with pip into the "
                         f"plugin's own folder <code>{self.plan.target}</code> (numpy is held below 2 "
                         "by constraints.txt, as QGIS needs)? The command:"
                         f"<br><code>{' '.join(self.command())}</code>")
        if self.plan.pip_requirements and not self.python:
            parts.append("<b>No Python with pip matching QGIS's Python was found</b>, so this cannot be done "
                         "from here: run the command above with the Python that runs QGIS, or run "
                         "<code>make setup</code> in a checkout of the plugin.")
        if self.plan.system_packages:
            parts.append(f"Also missing: <b>{', '.join(self.plan.system_packages)}</b>. {SYSTEM_HINT}")
        return "<br><br>".join(parts) or "All the packages Street2GIS needs are importable."

    def install(self):
        """Run pip (the user clicked Install)."""
        self.install_button.setEnabled(False)
        self.plan.target.mkdir(parents=True, exist_ok=True)
        self.progress.setRange(0, 0)  # busy: pip does not say how much is left
        self.status.setText("Installing…")
        self.process = QProcess(self)
        self.process.setProcessChannelMode(QProcess.MergedChannels)
        self.process.readyReadStandardOutput.connect(self._read_output)
        self.process.finished.connect(self._finished)
        self.process.errorOccurred.connect(self._failed_to_start)
        command = self.command()
        self.log.appendPlainText("$ " + " ".join(command))
        self.process.start(command[0], command[1:])

    def _read_output(self):
        text = bytes(self.process.readAllStandardOutput()).decode(errors="replace")
        for line in text.splitlines():
            if line.strip():
                self.log.appendPlainText(line)
                self.status.setText(line.strip()[:120])

    def _failed_to_start(self, error):
        if error == QProcess.FailedToStart:
            self._finished(-1, None)

    def _finished(self, exit_code, _status=None):
        self.progress.setRange(0, 1)
        self.progress.setValue(1 if exit_code == 0 else 0)
        self.succeeded = exit_code == 0
        if self.succeeded:
            dependencies.add_dependency_paths(self.plugin_root)
            importlib.invalidate_caches()
            self.status.setText(f"Installed into {self.plan.target}. The algorithms can run now.")
        else:
            self.status.setText("pip failed (see the log). Nothing outside the plugin folder was changed.")
            self.install_button.setEnabled(True)
